"""Scene and render: the only module of rsobench that imports ``bpy`` (Blender 5.0).

``bpy`` (and ``bmesh``/``mathutils``) are imported lazily, inside the functions that need
them, so that ``import rsobench.sim.scene`` is cheap and works in processes that never render
(the geometry of the procedural ISS, :func:`iss_geometry`, is plain numpy).

Frames and conventions (these must not drift; see DESIGN.md "Conventions")
--------------------------------------------------------------------------
Blender world
    The object sits at the world origin. The camera is a perspective camera at world
    position ``(0, 0, range_m)`` with identity rotation: Blender cameras look along their
    local -Z with +Y up, so it looks down the world -Z axis at the object.

OpenCV camera frame (x right, y down, z along the optical axis into the scene)
    ``p_cam = R_CAM_WORLD @ p_world + t`` with ``R_CAM_WORLD = diag(1, -1, -1)`` and
    ``t = (0, 0, range_m)``.

Object rotation
    ``obj.rotation_mode = 'XYZ'`` and ``obj.rotation_euler = euler_xyz`` (radians), i.e.
    ``scipy.spatial.transform.Rotation.from_euler('xyz', euler_xyz)`` (extrinsic x, then y,
    then z) maps body -> world. Hence the label of record, body -> camera, is
    ``R = R_CAM_WORLD @ Rotation.from_euler('xyz', euler_xyz).as_matrix()`` and
    ``p_cam = R @ p_body + t``.

Intrinsics (pinhole, pixel centres at integer + 0.5)
    ``fx = fy = focal_length_m / (pixel_pitch_um * 1e-6)``, ``cx = width / 2``,
    ``cy = height / 2``; a point projecting to ``(u, v)`` lands in pixel column
    ``floor(u)``, row ``floor(v)`` (row 0 = top row of the returned array). Blender: lens =
    ``focal_length_m * 1000`` mm, ``sensor_fit = 'HORIZONTAL'``, sensor width =
    ``width * pixel_pitch_um / 1000`` mm, no shift, square pixels.

Sun
    One Sun lamp of 1360 W/m^2, angular diameter 0.53 deg. ``sun_direction_cam`` is the
    unit vector from the object toward the sun in the OpenCV camera frame; in the world it
    is ``R_CAM_WORLD.T @ sun_direction_cam``, and the lamp's local +Z points along it (Blender
    sun lamps shine along their local -Z). The world background is black (strength 0).

Photometric scale
    Blender writes scene-linear OpenEXR (the view transform does not apply to EXR). The
    three channels are averaged and scaled by ``exposure * pi / 1360``, so that a white
    (albedo 1) Lambertian plate facing the sun, seen face-on, reads exactly ``exposure``.

Body frame of the procedural ISS (``model = "iss"``)
    Origin at the centre of the S0 truss segment (where the truss crosses the module
    stack). +x along the pressurized module stack toward the US segment's forward end
    (Harmony / PMA-2, the ram direction of the real station), +y along the integrated truss
    toward starboard (S1 ... S6), +z = x cross y (nadir; the modules hang below the truss
    at z = +4.5 m). This is the station's usual analysis frame (X ram, Y starboard,
    Z nadir). The eight legacy solar-array wings are shown at zero SARJ and beta angles:
    each wing extends along +z or -z from the truss, the blanket plane is the y-z plane
    (cells face +x, the Kapton back faces -x). The 2021+ roll-out arrays (iROSA) are not
    modelled. Units: metres.

User models (``model`` = path to a .blend, .glb, .gltf or .obj file)
    The body frame is the model's own coordinate system, as written in the file, times
    ``model_scale`` (metres per model unit); nothing is recentred or reoriented:
    - ``.obj``: the file's x, y, z are the body x, y, z (imported with Blender's axis
      conversion turned off: forward = +Y, up = +Z).
    - ``.glb``/``.gltf``: the glTF scene coordinates (node transforms applied) are the body
      coordinates; Blender's importer converts glTF's +Y-up to Blender's +Z-up and that
      conversion is undone, so the same model exported by Blender as .obj and as .gltf
      (both +Y up by default) gives the same body frame.
    - ``.blend``: the Blender world coordinates of the file's mesh objects (parents,
      object transforms and modifiers applied); objects hidden from rendering are skipped.
    All mesh objects are joined into one mesh object, so one rotation drives all of them.
    Materials are kept as the file gives them (an OBJ ``Kd 1 1 1``/``Ks 0 0 0`` material
    becomes a white, specular-free Principled BSDF, i.e. a Lambertian of albedo 1); faces
    without a material get ``rsobench_default`` (grey 0.8, roughness 0.5).

Render settings (from the measurements in DESIGN.md)
    Cycles on the CPU, rendered directly at the target resolution, BOX pixel filter of
    width 1 px, adaptive sampling off, every denoiser off, fixed ``cycles.seed`` (not
    animated), persistent data on, fixed thread count when ``threads > 0``, light paths of
    at most 4 bounces (diffuse 2, glossy 2, transmission 0, volume 0, transparent 2),
    caustics off, no sample clamping (clamping at Blender's default of 10 would cut
    indirect light badly on this W/m^2 scale, where a white plate reads ~433).
    A tiny linked duplicate of the mesh (scale 1e-6, 10 km away, visible to shadow rays
    only) gives the mesh a second user, so Cycles keeps the object transform out of the
    vertices and does not rebuild the BVH when the orientation changes.
    The output is bit-identical for the same euler and config, across renders, renderers
    and processes.

Precision at the true range
    Cycles traces in float32; at 650 km a ray origin's spacing is 6 cm. Checked against
    an orthographic camera 1 km away (an exact parallel projection, no precision issue),
    same seed: at 240 x 135 (256 spp) the total flux agrees to < 6e-4 and no pixel
    differs by more than 1% of the peak; at 1920 x 1080 (0.24 m pixels) the flux agrees
    to < 4e-4 and the differences sit on edges and specular glints, as expected from the
    ~1e-4 difference between the two projections. No shadow acne, cracks or missing
    parts, so the camera stays a true perspective camera at the true range. One
    degenerate case exists at any range: where a triangle edge passes exactly through a
    sample position, the shadow ray from that sample can hit the coplanar neighbour
    triangle and the sample goes dark (seen once, 1 sample in 1 pixel, for an axis-aligned
    plate whose diagonal ran through a pixel centre; 0 of 128,000 samples over 20 random
    orientations of a tessellated plate).

Processes and threads
    Blender has one global state per process. Building a renderer factory-resets it; a
    renderer whose scene was replaced by another one rebuilds its own on its next render.
    Keep one renderer per process (:func:`get_renderer`). Builds and renders are
    serialised by a module lock, so worker threads of one process may share it.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rsobench.errors import SpecError

__all__ = [
    "R_CAM_WORLD",
    "SUN_IRRADIANCE_W_M2",
    "SUN_ANGLE_DEG",
    "MODEL_EXTENSIONS",
    "ISS_MATERIALS",
    "SceneConfig",
    "SceneRenderer",
    "get_renderer",
    "intrinsics",
    "iss_geometry",
]

#: Rotation world -> OpenCV camera frame for the fixed camera (identity-rotation Blender
#: camera at (0, 0, range_m) looking along world -Z): p_cam = R_CAM_WORLD @ p_world + t,
#: t = (0, 0, range_m).
R_CAM_WORLD: np.ndarray = np.diag([1.0, -1.0, -1.0])
R_CAM_WORLD.setflags(write=False)

#: Sun lamp strength (irradiance at normal incidence), W/m^2.
SUN_IRRADIANCE_W_M2 = 1360.0
#: Angular diameter of the sun lamp, degrees.
SUN_ANGLE_DEG = 0.53
#: File extensions accepted for a user model.
MODEL_EXTENSIONS = (".blend", ".glb", ".gltf", ".obj")

# Light paths (documented in the module docstring).
_BOUNCES = dict(
    max_bounces=4,
    diffuse_bounces=2,
    glossy_bounces=2,
    transmission_bounces=0,
    volume_bounces=0,
    transparent_max_bounces=2,
)
# The BVH keeper: a linked duplicate of the mesh, this small and this far away.
_KEEPER_SCALE = 1e-6
_KEEPER_LOCATION = (10_000.0, 0.0, 0.0)


# --------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneConfig:
    """Everything that defines a scene; equal configs give bit-identical renders.

    Attributes
    ----------
    model : str
        ``"iss"`` for the procedural ISS, or the (absolute) path of a ``.blend``,
        ``.glb``, ``.gltf`` or ``.obj`` file.
    model_scale : float
        Metres per model unit (1.0 for ``"iss"``, which is built in metres).
    resolution : tuple[int, int]
        ``(width, height)`` in pixels, e.g. ``(240, 135)``.
    pixel_pitch_um : float
        Effective (binned) pixel size in micrometres, e.g. ``2.9 * 8 = 23.2``.
    focal_length_m : float
        Focal length in metres, e.g. ``8.0``.
    range_m : float
        Slant range observer -> object in metres; the camera sits at this distance.
    sun_direction_cam : tuple[float, float, float]
        Unit vector from the object toward the sun, OpenCV camera frame (normalised here).
    samples : int
        Cycles samples per pixel.
    seed : int
        ``cycles.seed``.
    exposure : float
        Value that a white Lambertian plate facing the sun, seen face-on, reads.
    threads : int
        Cycles threads; 0 = all cores.
    """

    model: str
    model_scale: float
    resolution: tuple[int, int]
    pixel_pitch_um: float
    focal_length_m: float
    range_m: float
    sun_direction_cam: tuple[float, float, float]
    samples: int
    seed: int
    exposure: float
    threads: int = 0

    def __post_init__(self) -> None:
        def bad(name: str, allowed: str) -> SpecError:
            return SpecError(f"SceneConfig.{name}", getattr(self, name), allowed)

        if not isinstance(self.model, (str, os.PathLike)) or not str(self.model):
            raise bad("model", '"iss" or the path of a .blend, .glb, .gltf or .obj file')
        object.__setattr__(self, "model", str(self.model))
        try:
            res = tuple(int(v) for v in self.resolution)
        except (TypeError, ValueError):
            raise bad("resolution", "(width, height), two positive integers") from None
        if len(res) != 2 or min(res) < 1 or any(
            float(a) != b for a, b in zip(self.resolution, res)
        ):
            raise bad("resolution", "(width, height), two positive integers")
        object.__setattr__(self, "resolution", res)
        try:
            sun = np.asarray(self.sun_direction_cam, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise bad("sun_direction_cam", "a 3-vector (unit vector toward the sun)") from None
        if sun.shape != (3,) or not np.all(np.isfinite(sun)) or np.linalg.norm(sun) < 1e-9:
            raise bad("sun_direction_cam", "a finite, non-zero 3-vector")
        sun = sun / np.linalg.norm(sun)
        object.__setattr__(self, "sun_direction_cam", tuple(float(v) for v in sun))
        for name in ("model_scale", "pixel_pitch_um", "focal_length_m", "range_m", "exposure"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise bad(name, "a positive finite number")
            if not (math.isfinite(float(v)) and float(v) > 0):
                raise bad(name, "a positive finite number")
            object.__setattr__(self, name, float(v))
        for name, lo in (("samples", 1), ("seed", 0), ("threads", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < lo:
                raise bad(name, f"an integer >= {lo}")
            object.__setattr__(self, name, int(v))
        if self.seed > 2**31 - 1:
            raise bad("seed", "an integer in [0, 2**31 - 1]")


def intrinsics(config: SceneConfig) -> np.ndarray:
    """Pinhole camera matrix K (3x3) of the render, pixel centres at integer + 0.5."""
    f_px = config.focal_length_m / (config.pixel_pitch_um * 1e-6)
    w, h = config.resolution
    return np.array([[f_px, 0.0, w / 2.0], [0.0, f_px, h / 2.0], [0.0, 0.0, 1.0]])


def _model_path(model: str) -> Path | None:
    """None for the procedural ISS, else the checked path of the user model."""
    if model == "iss":
        return None
    path = Path(model).expanduser()
    allowed = (
        '"iss" or the path of an existing model file with extension '
        + ", ".join(MODEL_EXTENSIONS)
    )
    if path.suffix.lower() not in MODEL_EXTENSIONS:
        raise SpecError("object.model", model, allowed)
    if not path.is_file():
        raise SpecError("object.model", model, allowed + " (file not found)")
    return path.resolve()


# --------------------------------------------------------------------------------------
# Procedural ISS: pure numpy geometry
# --------------------------------------------------------------------------------------

#: Materials of the procedural ISS, in material-slot order: name -> Principled BSDF inputs.
ISS_MATERIALS: dict[str, dict[str, Any]] = {
    # Aluminium truss, longerons, masts, rings.
    "iss_truss_metal": dict(base_color=(0.62, 0.62, 0.62), metallic=1.0, roughness=0.45),
    # Silicon cells under glass: dark blue-black, glossy.
    "iss_solar_cell": dict(
        base_color=(0.015, 0.022, 0.06), metallic=0.0, roughness=0.12, specular=0.5, ior=1.5
    ),
    # Back of the array blankets (Kapton).
    "iss_array_back": dict(base_color=(0.42, 0.28, 0.12), metallic=0.0, roughness=0.7),
    # Thermal radiator panels: white diffuse paint.
    "iss_radiator_white": dict(
        base_color=(0.8, 0.8, 0.8), metallic=0.0, roughness=0.85, specular=0.2
    ),
    # Beta-cloth / MLI covers of the US, European and Japanese modules.
    "iss_module_white": dict(
        base_color=(0.72, 0.72, 0.70), metallic=0.0, roughness=0.75, specular=0.3
    ),
    # Russian segment covers (greyer, slightly green).
    "iss_module_russian": dict(
        base_color=(0.55, 0.57, 0.52), metallic=0.0, roughness=0.6, specular=0.4
    ),
    # Gold-coloured foil / anodised parts on payloads and vehicles.
    "iss_gold_foil": dict(base_color=(0.85, 0.62, 0.28), metallic=1.0, roughness=0.35),
    # Dark equipment boxes, windows, heat shields.
    "iss_dark": dict(base_color=(0.06, 0.06, 0.065), metallic=0.0, roughness=0.45),
}
_M = {name: i for i, name in enumerate(ISS_MATERIALS)}

_DEFAULT_MATERIAL = dict(base_color=(0.8, 0.8, 0.8), metallic=0.0, roughness=0.5)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _frame(d, hint=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Rotation whose third column is unit(d) and whose first column is near ``hint``."""
    d = _unit(d)
    h = np.asarray(hint, dtype=float)
    if abs(float(h @ d)) > 0.99 * np.linalg.norm(h):
        h = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = _unit(h - (h @ d) * d)
    e2 = np.cross(d, e1)
    return np.column_stack([e1, e2, d])


class _MeshBuilder:
    """Accumulates boxes, bars, cylinders and spheres as one polygon mesh (numpy)."""

    # Unit cube corners and outward CCW faces in the order z-, z+, y-, x+, y+, x-.
    _CUBE_V = np.array(
        [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
         [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=float) * 0.5
    _CUBE_F = ((0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7))

    def __init__(self) -> None:
        self.verts: list[np.ndarray] = []
        self.faces: list[tuple[int, ...]] = []
        self.mats: list[int] = []
        self.smooth: list[bool] = []
        self._n = 0

    def _add(self, v: np.ndarray, faces, mats, smooth) -> None:
        self.verts.append(np.asarray(v, dtype=float))
        off = self._n
        self.faces.extend(tuple(off + i for i in f) for f in faces)
        self.mats.extend(mats)
        self.smooth.extend(smooth)
        self._n += len(v)

    def box(self, center, size, mat, rot=None, face_mats=None) -> None:
        """Box of ``size`` (local x, y, z) at ``center``; ``rot`` columns = local axes."""
        R = np.eye(3) if rot is None else np.asarray(rot, dtype=float)
        v = (self._CUBE_V * np.asarray(size, dtype=float)) @ R.T + np.asarray(center, float)
        mats = [_M[m] for m in face_mats] if face_mats else [_M[mat]] * 6
        self._add(v, self._CUBE_F, mats, [False] * 6)

    def bar(self, p0, p1, width, mat, hint=(0.0, 0.0, 1.0), depth=None) -> None:
        """Square (width x depth) beam from p0 to p1."""
        p0 = np.asarray(p0, float)
        p1 = np.asarray(p1, float)
        d = p1 - p0
        R = _frame(d, hint)
        self.box((p0 + p1) / 2, (width, width if depth is None else depth, np.linalg.norm(d)),
                 mat, rot=R)

    def cylinder(self, p0, p1, r0, mat, r1=None, segments=24, caps=True, smooth=True,
                 cap_mat=None) -> None:
        """Cylinder / truncated cone from p0 (radius r0) to p1 (radius r1)."""
        r1 = r0 if r1 is None else r1
        p0 = np.asarray(p0, float)
        p1 = np.asarray(p1, float)
        R = _frame(p1 - p0)
        L = float(np.linalg.norm(p1 - p0))
        th = 2 * np.pi * np.arange(segments) / segments
        c, s = np.cos(th), np.sin(th)
        ring0 = np.column_stack([r0 * c, r0 * s, np.zeros(segments)])
        ring1 = np.column_stack([r1 * c, r1 * s, np.full(segments, L)])
        local = [ring0, ring1]
        n = segments
        faces = [(i, (i + 1) % n, n + (i + 1) % n, n + i) for i in range(n)]
        mats = [_M[mat]] * n
        sm = [smooth] * n
        if caps:
            # Separate cap vertices, so that smooth sides do not bend the cap normals.
            local += [ring0, ring1]
            faces.append(tuple(2 * n + i for i in reversed(range(n))))
            faces.append(tuple(3 * n + i for i in range(n)))
            mats += [_M[cap_mat or mat]] * 2
            sm += [False, False]
        v = np.vstack(local) @ R.T + p0
        self._add(v, faces, mats, sm)

    def sphere(self, center, radius, mat, segments=20, rings=10) -> None:
        center = np.asarray(center, float)
        verts = [np.array([0.0, 0.0, -radius])]
        for k in range(1, rings):
            phi = -np.pi / 2 + np.pi * k / rings
            th = 2 * np.pi * np.arange(segments) / segments
            verts += list(np.column_stack([radius * np.cos(phi) * np.cos(th),
                                           radius * np.cos(phi) * np.sin(th),
                                           np.full(segments, radius * np.sin(phi))]))
        verts.append(np.array([0.0, 0.0, radius]))
        v = np.vstack(verts) + center
        n = segments
        top = len(v) - 1

        def ring(k, i):  # k = 0 .. rings-2
            return 1 + k * n + (i % n)

        faces = [(0, ring(0, i + 1), ring(0, i)) for i in range(n)]
        for k in range(rings - 2):
            faces += [(ring(k, i), ring(k, i + 1), ring(k + 1, i + 1), ring(k + 1, i))
                      for i in range(n)]
        faces += [(ring(rings - 2, i), ring(rings - 2, i + 1), top) for i in range(n)]
        self._add(v, faces, [_M[mat]] * len(faces), [True] * len(faces))

    def lattice(self, p0, p1, half, bay, longeron, brace, mat, hint=(1.0, 0.0, 0.0)) -> None:
        """Box-beam lattice from p0 to p1: 4 longerons, frames every ``bay``, diagonals."""
        p0 = np.asarray(p0, float)
        p1 = np.asarray(p1, float)
        R = _frame(p1 - p0, hint)
        a, b, d = R[:, 0], R[:, 1], R[:, 2]
        L = float(np.linalg.norm(p1 - p0))
        nb = max(1, int(round(L / bay)))
        corners = [(+1, +1), (-1, +1), (-1, -1), (+1, -1)]

        def pt(s, ca, cb):
            return p0 + s * d + half * (ca * a + cb * b)

        for ca, cb in corners:
            self.bar(pt(0, ca, cb), pt(L, ca, cb), longeron, mat, hint=a)
        for k in range(nb + 1):
            s = L * k / nb
            for j in range(4):
                self.bar(pt(s, *corners[j]), pt(s, *corners[(j + 1) % 4]), brace, mat, hint=d)
        for k in range(nb):
            s0, s1 = L * k / nb, L * (k + 1) / nb
            if k % 2:
                s0, s1 = s1, s0
            for j in range(4):
                self.bar(pt(s0, *corners[j]), pt(s1, *corners[(j + 1) % 4]), brace, mat, hint=d)

    def arrays(self):
        v = np.vstack(self.verts) if self.verts else np.zeros((0, 3))
        return v, list(self.faces), np.asarray(self.mats, np.int32), np.asarray(self.smooth)


def _solar_wing(mb: _MeshBuilder, y_mast: float, zsign: float) -> None:
    """One legacy ISS solar array wing (two blankets and a mast) along zsign * z."""
    z0 = 2.6           # wing root: beta gimbal / blanket boxes, just outside the truss
    z_box = 3.3        # blanket box top
    length = 33.4      # blanket length
    blanket_w = 4.8    # each blanket's width (along y)
    gap = 2.0          # between the blankets, where the mast runs
    panels = 14        # visible panel bands per blanket
    t = 0.04           # blanket thickness (along x)
    x_wing = 0.0
    zs = zsign
    # Beta gimbal + blanket boxes at the root.
    mb.box((x_wing, y_mast, zs * (z0 + z_box) / 2), (0.9, 2 * blanket_w + gap, z_box - z0),
           "iss_truss_metal")
    mb.cylinder((x_wing, y_mast, zs * 2.2), (x_wing, y_mast, zs * z0), 0.7, "iss_truss_metal",
                segments=16)
    face_cells = ["iss_array_back"] * 6
    face_cells[3] = "iss_solar_cell"  # +x face
    face_cells[5] = "iss_array_back"  # -x face
    seg = length / panels
    for side in (-1.0, 1.0):
        yc = y_mast + side * (gap / 2 + blanket_w / 2)
        for k in range(panels):
            za = z_box + 0.2 + k * seg
            mb.box((x_wing, yc, zs * (za + (seg - 0.12) / 2)), (t, blanket_w, seg - 0.12), "",
                   face_mats=face_cells)
        # Guide wires / tension bar edges along the blanket sides.
        for e in (-1.0, 1.0):
            y_e = yc + e * (blanket_w / 2 + 0.03)
            mb.bar((x_wing, y_e, zs * z_box), (x_wing, y_e, zs * (z_box + 0.2 + length)),
                   0.05, "iss_truss_metal", hint=(1.0, 0.0, 0.0))
    z_tip = z_box + 0.2 + length
    # Tip fitting across the whole wing.
    mb.box((x_wing, y_mast, zs * (z_tip + 0.15)), (0.35, 2 * blanket_w + gap, 0.3),
           "iss_truss_metal")
    # Mast: slender lattice between the blankets.
    mb.lattice((x_wing, y_mast, zs * z_box), (x_wing, y_mast, zs * z_tip), 0.4, 2.2, 0.07,
               0.04, "iss_truss_metal", hint=(1.0, 0.0, 0.0))


def _panel_stack(mb, origin, along, width_dir, n, panel_len, width, mat, gap=0.12,
                 thickness=0.06) -> None:
    """A row of n flat panels starting at origin along ``along``, ``width`` wide."""
    along = _unit(along)
    width_dir = _unit(width_dir)
    normal = np.cross(along, width_dir)
    R = np.column_stack([width_dir, normal, along])
    for k in range(n):
        c = np.asarray(origin, float) + along * (k * (panel_len + gap) + panel_len / 2)
        mb.box(c, (width, thickness, panel_len), mat, rot=R)


def _small_array(mb, root, along, width_dir, n_panels, panel_len, width) -> None:
    """Small solar wing (Zvezda, Soyuz, Progress): a boom and n panels of cells."""
    root = np.asarray(root, float)
    along = _unit(along)
    mb.bar(root, root + along * 0.8, 0.12, "iss_truss_metal", hint=width_dir)
    _panel_stack(mb, root + along * 0.8, along, width_dir, n_panels, panel_len, width,
                 "iss_solar_cell", gap=0.08, thickness=0.04)


def _soyuz_like(mb, dock, axis, arrays_dir, progress=False) -> None:
    """Soyuz or Progress docked at ``dock`` with its long axis along ``axis`` (outward)."""
    axis = _unit(axis)
    dock = np.asarray(dock, float)
    p = dock
    if progress:
        # Cargo module, refuelling module, service module.
        mb.cylinder(p, p + axis * 0.4, 0.5, "iss_truss_metal", r1=1.1, segments=20)
        mb.cylinder(p + axis * 0.4, p + axis * 3.1, 1.1, "iss_module_russian", segments=20)
        mb.cylinder(p + axis * 3.1, p + axis * 4.4, 1.1, "iss_gold_foil", r1=1.36, segments=20)
    else:
        mb.sphere(p + axis * 1.2, 1.15, "iss_module_russian", segments=18, rings=9)
        mb.cylinder(p + axis * 2.3, p + axis * 4.4, 1.0, "iss_module_russian", r1=1.1,
                    segments=20)
    mb.cylinder(p + axis * 4.4, p + axis * 7.0, 1.36, "iss_module_russian", segments=20,
                cap_mat="iss_dark")
    for sgn in (-1.0, 1.0):
        root = p + axis * 6.3 + sgn * 1.36 * _unit(arrays_dir)
        _small_array(mb, root, sgn * np.asarray(arrays_dir, float), axis, 4, 0.95, 1.2)


def iss_geometry() -> tuple[np.ndarray, list[tuple[int, ...]], np.ndarray, np.ndarray]:
    """Procedural ISS in its body frame (metres), see the module docstring.

    Returns ``(vertices (N, 3), faces (list of vertex-index tuples), material index per
    face (into ISS_MATERIALS), smooth flag per face)``.
    """
    mb = _MeshBuilder()
    X, Y, Z = np.eye(3)
    zm = 4.5  # axis of the USOS module stack (below the truss, nadir side)

    # ---------------- Integrated truss (S6 ... P6), ~109 m ----------------------------
    y_tip = 54.5
    half = 2.15
    for ya, yb in ((-y_tip, -27.6), (-26.4, 26.4), (27.6, y_tip)):
        mb.lattice((0, ya, 0), (0, yb, 0), half, 4.5, 0.28, 0.16, "iss_truss_metal")
    # S0 centre segment: mostly solid box on top of Destiny, plus struts.
    mb.box((0, 0, 0), (3.8, 13.4, 3.6), "iss_truss_metal")
    mb.box((0, 0, -1.9), (3.0, 9.0, 0.4), "iss_module_white")
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            mb.bar((sx * 1.6, sy * 5.0, 1.8), (sx * 1.2, sy * 3.0, zm - 2.1), 0.25,
                   "iss_truss_metal")
    # Equipment inside S1/P1 and S3/P3 bays (the real truss is full of boxes).
    for sy in (-1.0, 1.0):
        for yc, size, mat in ((9.5, (2.6, 3.6, 2.4), "iss_truss_metal"),
                              (14.5, (2.2, 3.0, 2.6), "iss_module_white"),
                              (18.8, (2.8, 2.4, 2.0), "iss_dark"),
                              (22.0, (2.4, 3.2, 2.6), "iss_truss_metal"),
                              (36.0, (2.6, 3.0, 2.0), "iss_dark"),
                              (50.5, (2.6, 3.0, 2.0), "iss_dark")):
            mb.box((0, sy * yc, 0), size, mat)
        # SARJ: the big rotary joint ring between S3/P3 and S4/P4.
        mb.cylinder((0, sy * 26.4, 0), (0, sy * 27.6, 0), 3.1, "iss_truss_metal", segments=32)
        # TRRJ rings at the S1/P1 radiator roots.
        mb.cylinder((0, sy * 6.7, 0), (0, sy * 7.3, 0), 2.6, "iss_truss_metal", segments=24)
        # Integrated equipment assemblies (batteries) of the photovoltaic modules.
        for ym in (33.6, 48.8):
            mb.box((-half - 0.6, sy * ym, 0), (1.2, 4.8, 3.4), "iss_module_white")
    # ExPRESS logistics carriers with payloads on S3 and P3, AMS-02 on S3 zenith.
    for sy, zs in ((1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0)):
        zc = zs * (half + 0.45)
        mb.box((0, sy * 23.0, zc), (4.2, 4.8, 0.5), "iss_truss_metal")
        for dx, dy, mat in ((-1.2, -1.3, "iss_gold_foil"), (1.1, -1.2, "iss_module_white"),
                            (-1.0, 1.2, "iss_module_white"), (1.2, 1.3, "iss_dark")):
            mb.box((dx, sy * 23.0 + dy, zc + zs * 0.7), (1.4, 1.6, 1.0), mat)
    mb.cylinder((0, 22.5, -half - 0.3), (0, 22.5, -half - 3.2), 1.6, "iss_truss_metal",
                segments=24, cap_mat="iss_module_white")
    mb.box((0, 22.5, -half - 1.75), (3.6, 2.6, 1.8), "iss_module_white")

    # ---------------- Photovoltaic modules: 4 (S4, S6, P4, P6) x 2 wings -----------------
    for ym in (-48.8, -33.6, 33.6, 48.8):
        for zs in (-1.0, 1.0):
            _solar_wing(mb, ym, zs)
    # PV radiators (one per PV module), between the inner and outer wings, along +-x.
    for sy in (-1.0, 1.0):
        for xs in (-1.0, 1.0):
            y_c = sy * 41.2
            mb.bar((xs * half, y_c, 0), (xs * (half + 1.2), y_c, 0), 0.3, "iss_truss_metal")
            _panel_stack(mb, (xs * (half + 1.2), y_c, 0), xs * X, Y, 7, 1.75, 3.2,
                         "iss_radiator_white", gap=0.15, thickness=0.08)

    # ---------------- Main (HRS) radiators on S1 and P1 --------------------------------
    tilt = math.radians(30.0)
    d_rad = np.array([-math.sin(tilt), 0.0, math.cos(tilt)])  # nadir, tilted aft
    for sy in (-1.0, 1.0):
        for k in range(3):
            y_c = sy * (10.2 + k * 3.7)
            root = np.array([0.0, y_c, half + 0.1])
            mb.bar(root - d_rad * 0.1, root + d_rad * 0.6, 0.35, "iss_truss_metal", hint=Y)
            _panel_stack(mb, root + d_rad * 0.6, d_rad, Y, 8, 2.8, 3.4, "iss_radiator_white",
                         gap=0.1, thickness=0.07)

    # ---------------- US segment pressurized modules (axis z = zm) ------------------------
    def xmod(x0, x1, r, mat="iss_module_white", cone=0.0, r_end=None, segs=32):
        """Module along x from x0 to x1 with optional conical end sections."""
        lo, hi = min(x0, x1), max(x0, x1)
        if cone > 0:
            re = r_end if r_end is not None else 0.72 * r
            mb.cylinder((lo, 0, zm), (lo + cone, 0, zm), re, mat, r1=r, segments=segs)
            mb.cylinder((lo + cone, 0, zm), (hi - cone, 0, zm), r, mat, segments=segs,
                        caps=False)
            mb.cylinder((hi - cone, 0, zm), (hi, 0, zm), r, mat, r1=re, segments=segs)
        else:
            mb.cylinder((lo, 0, zm), (hi, 0, zm), r, mat, segments=segs)

    # Destiny (US Lab) under S0, Harmony (Node 2) forward, Unity (Node 1) aft.
    xmod(-4.25, 4.25, 2.15, cone=0.7)
    xmod(4.25, 11.45, 2.2, cone=0.5)
    xmod(-9.75, -4.25, 2.3, cone=0.4)
    # PMA-2 + IDA-2 + a docked Crew Dragon on Harmony forward.
    mb.cylinder((11.45, 0, zm), (12.9, 0, zm), 1.3, "iss_truss_metal", r1=0.95, segments=24)
    mb.cylinder((12.9, 0, zm), (13.5, 0, zm), 1.05, "iss_truss_metal", segments=24)
    mb.cylinder((13.5, 0, zm), (14.2, 0, zm), 0.7, "iss_module_white", r1=0.9, segments=24)
    mb.cylinder((14.2, 0, zm), (16.6, 0, zm), 0.9, "iss_module_white", r1=1.85, segments=32,
                cap_mat="iss_dark")
    mb.cylinder((16.6, 0, zm), (19.4, 0, zm), 1.85, "iss_module_white", segments=32)
    # Half of the Dragon trunk carries cells.
    mb.box((18.0, 0, zm - 1.4), (2.6, 2.6, 0.9), "iss_solar_cell")
    # Columbus (starboard) and Kibo (port) on Harmony.
    xc = 7.85
    mb.cylinder((xc, 2.2, zm), (xc, 8.6, zm), 2.25, "iss_module_white", segments=32)
    mb.cylinder((xc, 8.6, zm), (xc, 9.3, zm), 2.25, "iss_module_white", r1=1.5, segments=32)
    for dz, dx in ((-2.5, -1.0), (-2.5, 1.0), (2.5, 0.0)):
        mb.box((xc + dx, 5.4, zm + dz), (1.3, 1.8, 0.8), "iss_gold_foil" if dz < 0 else
               "iss_module_white")
    mb.cylinder((xc, -2.2, zm), (xc, -12.8, zm), 2.2, "iss_module_white", segments=32)
    mb.cylinder((xc, -12.8, zm), (xc, -13.4, zm), 2.2, "iss_module_white", r1=1.6, segments=32)
    # Kibo logistics module (ELM-PS) on the zenith side of the PM.
    mb.cylinder((xc, -8.0, zm - 2.1), (xc, -8.0, zm - 6.3), 2.2, "iss_module_white",
                segments=32)
    # Kibo exposed facility with payloads, and its robotic arm.
    mb.box((xc, -16.4, zm), (5.0, 5.6, 1.1), "iss_truss_metal")
    for dx, dy, mat in ((-1.5, -1.5, "iss_gold_foil"), (1.5, -1.5, "iss_module_white"),
                        (-1.5, 1.3, "iss_module_white"), (1.5, 1.3, "iss_dark"),
                        (0.0, -0.1, "iss_gold_foil")):
        mb.box((xc + dx, -16.4 + dy, zm - 1.1), (1.8, 1.0, 1.1), mat)
    mb.bar((xc - 1.8, -13.6, zm - 2.3), (xc - 1.8, -17.0, zm - 4.5), 0.35, "iss_module_white")
    mb.bar((xc - 1.8, -17.0, zm - 4.5), (xc - 1.8, -19.5, zm - 2.0), 0.3, "iss_module_white")
    # Tranquility (Node 3) on Unity port, with the Cupola (nadir) and Leonardo (forward).
    xt = -7.0
    mb.cylinder((xt, -2.3, zm), (xt, -9.0, zm), 2.25, "iss_module_white", segments=32)
    mb.cylinder((xt, -5.0, zm + 2.1), (xt, -5.0, zm + 3.3), 1.5, "iss_truss_metal",
                segments=16, caps=False)
    mb.cylinder((xt, -5.0, zm + 3.3), (xt, -5.0, zm + 3.9), 1.5, "iss_dark", r1=0.75,
                segments=16)
    mb.cylinder((xt + 2.1, -5.4, zm), (xt + 8.2, -5.4, zm), 2.25, "iss_module_white",
                segments=32)
    # Quest airlock on Unity starboard, with its gas tanks.
    mb.cylinder((xt, 2.3, zm), (xt, 5.2, zm), 2.0, "iss_module_white", segments=28)
    mb.cylinder((xt, 5.2, zm), (xt, 7.3, zm), 1.05, "iss_module_white", segments=20)
    for dx in (-1.5, 1.5):
        mb.sphere((xt + dx, 4.2, zm + 2.4), 0.6, "iss_module_white", segments=12, rings=6)
    # PMA-1 to the Russian segment.
    mb.cylinder((-9.75, 0, zm), (-11.3, 0, zm), 1.3, "iss_truss_metal", r1=1.1, segments=24)

    # ---------------- Russian segment -----------------------------------------------
    # Zarya (FGB): narrow front, fat body.
    mb.cylinder((-11.3, 0, zm), (-13.6, 0, zm), 1.35, "iss_module_russian", r1=2.05,
                segments=32)
    mb.cylinder((-13.6, 0, zm), (-23.9, 0, zm), 2.05, "iss_module_russian", segments=32)
    for sgn in (-1.0, 1.0):  # radiator strips along Zarya
        mb.box((-18.7, sgn * 2.1, zm), (8.0, 0.1, 1.6), "iss_radiator_white")
    # Rassvet (MRM-1) on Zarya nadir, with a Soyuz.
    mb.cylinder((-12.5, 0, zm + 1.3), (-12.5, 0, zm + 7.3), 1.17, "iss_module_russian",
                segments=24)
    _soyuz_like(mb, (-12.5, 0, zm + 7.3), Z, Y)
    # Zvezda: transfer compartment (sphere), small and large working compartments.
    xz = -25.15
    mb.sphere((xz, 0, zm), 1.3, "iss_module_russian", segments=24, rings=12)
    mb.cylinder((-26.2, 0, zm), (-30.0, 0, zm), 1.45, "iss_module_russian", segments=32)
    mb.cylinder((-30.0, 0, zm), (-31.3, 0, zm), 1.45, "iss_module_russian", r1=2.07,
                segments=32, caps=False)
    mb.cylinder((-31.3, 0, zm), (-35.9, 0, zm), 2.07, "iss_module_russian", segments=32)
    mb.cylinder((-35.9, 0, zm), (-37.2, 0, zm), 1.1, "iss_module_russian", segments=24)
    # Zvezda's own solar arrays (span ~29.7 m) along +-y.
    for sgn in (-1.0, 1.0):
        _small_array(mb, (-34.0, sgn * 2.07, zm), sgn * Y, X, 6, 1.95, 3.0)
    # Progress at Zvezda aft.
    _soyuz_like(mb, (-37.2, 0, zm), -X, Y, progress=True)
    # Poisk (MRM-2) on Zvezda zenith, Nauka (MLM) + Prichal on Zvezda nadir.
    mb.cylinder((xz, 0, zm - 1.2), (xz, 0, zm - 5.2), 1.27, "iss_module_russian", segments=24)
    mb.cylinder((xz, 0, zm + 1.2), (xz, 0, zm + 4.0), 1.45, "iss_module_russian", segments=28)
    mb.cylinder((xz, 0, zm + 4.0), (xz, 0, zm + 14.2), 2.1, "iss_module_russian", segments=32)
    mb.box((xz + 2.3, 0, zm + 9.5), (0.1, 2.2, 5.0), "iss_radiator_white")
    mb.sphere((xz, 0, zm + 15.5), 1.3, "iss_module_russian", segments=20, rings=10)
    # Canadarm2 on its mobile base on the truss' forward face.
    mb.box((half + 0.5, 4.0, 0), (1.0, 4.0, 4.0), "iss_truss_metal")
    shoulder = np.array([half + 1.2, 4.0, -1.0])
    elbow = np.array([half + 5.0, -1.0, -5.5])
    wrist = np.array([half + 6.5, -6.0, -0.5])
    mb.cylinder(shoulder, elbow, 0.19, "iss_module_white", segments=12)
    mb.cylinder(elbow, wrist, 0.19, "iss_module_white", segments=12)
    for p in (shoulder, elbow, wrist):
        mb.sphere(p, 0.38, "iss_truss_metal", segments=10, rings=5)
    return mb.arrays()


# --------------------------------------------------------------------------------------
# bpy side
# --------------------------------------------------------------------------------------

_LOCK = threading.RLock()  # bpy is not thread-safe: one build or render at a time
_ACTIVE: "SceneRenderer | None" = None  # the renderer whose scene is in Blender now
_CACHED: "SceneRenderer | None" = None  # get_renderer's per-process renderer


def _principled(name: str, params: dict[str, Any]):
    import bpy

    mat = bpy.data.materials.new(name)
    nodes = mat.node_tree.nodes
    bsdf = next(n for n in nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    r, g, b = params["base_color"]
    bsdf.inputs["Base Color"].default_value = (r, g, b, 1.0)
    bsdf.inputs["Metallic"].default_value = params.get("metallic", 0.0)
    bsdf.inputs["Roughness"].default_value = params.get("roughness", 0.5)
    bsdf.inputs["IOR"].default_value = params.get("ior", 1.5)
    bsdf.inputs["Specular IOR Level"].default_value = params.get("specular", 0.5)
    mat.diffuse_color = (r, g, b, 1.0)
    return mat


def _material_summary(mat) -> dict[str, Any]:
    """JSON-able description of a material (Principled inputs where there is one)."""
    out: dict[str, Any] = {"name": mat.name if mat is not None else None}
    if mat is None or mat.node_tree is None:
        return out
    bsdfs = [n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"]
    out["nodes"] = sorted({n.bl_idname for n in mat.node_tree.nodes})
    if bsdfs:
        bsdf = bsdfs[0]

        def val(key):
            sock = bsdf.inputs[key]
            if sock.is_linked:
                return "linked"
            v = sock.default_value
            try:
                return [round(float(x), 6) for x in v]
            except TypeError:
                return round(float(v), 6)

        for key, label in (("Base Color", "base_color"), ("Metallic", "metallic"),
                           ("Roughness", "roughness"), ("IOR", "ior"),
                           ("Specular IOR Level", "specular_ior_level")):
            out[label] = val(key)
    return out


class SceneRenderer:
    """One Blender scene, built once, rendered at many orientations.

    Blender holds one global state per process: building a second renderer resets it, and
    a renderer whose scene was replaced rebuilds its own on its next :meth:`render` (this
    costs a build; keep one renderer per process, see :func:`get_renderer`).
    """

    def __init__(self, config: SceneConfig, workdir: str | Path):
        if not isinstance(config, SceneConfig):
            raise TypeError("config must be a SceneConfig")
        self.config = config
        self._model_path = _model_path(config.model)  # SpecError before touching bpy
        self.workdir = Path(workdir)
        self._closed = False
        self._frames = 0
        self._info: dict[str, Any] = {}
        with _LOCK:
            self._build()

    # ---------------------------------------------------------------- build
    def _build(self) -> None:
        global _ACTIVE
        bpy = _import_bpy()

        t0 = time.perf_counter()
        self.workdir.mkdir(parents=True, exist_ok=True)
        _ACTIVE = None
        bpy.ops.wm.read_factory_settings(use_empty=True)
        cfg = self.config
        scene = bpy.context.scene

        # ---- model
        if self._model_path is None:
            mesh = self._build_iss_mesh()
            source = "procedural ISS (rsobench.sim.scene.iss_geometry)"
        else:
            mesh = self._import_user_mesh(self._model_path)
            source = str(self._model_path)
        if cfg.model_scale != 1.0:
            from mathutils import Matrix

            mesh.transform(Matrix.Scale(cfg.model_scale, 4))
        mesh.update()
        obj = bpy.data.objects.new("rso", mesh)
        scene.collection.objects.link(obj)
        obj.rotation_mode = "XYZ"
        obj.location = (0.0, 0.0, 0.0)
        obj.rotation_euler = (0.0, 0.0, 0.0)
        self._obj = obj
        # Second user of the mesh: keeps Cycles from baking the object transform into the
        # vertices (which rebuilds the BVH every orientation).
        keeper = bpy.data.objects.new("rso_bvh_keeper", mesh)
        scene.collection.objects.link(keeper)
        keeper.location = _KEEPER_LOCATION
        keeper.scale = (_KEEPER_SCALE,) * 3
        keeper.visible_camera = False
        keeper.visible_diffuse = False
        keeper.visible_glossy = False
        keeper.visible_transmission = False
        keeper.visible_volume_scatter = False
        keeper.visible_shadow = True
        self._keeper = keeper

        # ---- camera
        cam_data = bpy.data.cameras.new("camera")
        cam_data.type = "PERSP"
        cam_data.lens_unit = "MILLIMETERS"
        lens_mm = cfg.focal_length_m * 1000.0
        sensor_mm = cfg.resolution[0] * cfg.pixel_pitch_um / 1000.0
        # Blender clamps lens and sensor width to >= 1 mm; only their ratio matters for
        # the projection, so scale both up together when either is below 1 mm.
        k = max(1.0, 1.0 / lens_mm, 1.0 / sensor_mm)
        cam_data.sensor_fit = "HORIZONTAL"
        cam_data.lens = lens_mm * k
        cam_data.sensor_width = sensor_mm * k
        ratio = cam_data.lens / cam_data.sensor_width
        if abs(ratio / (lens_mm / sensor_mm) - 1.0) > 1e-6:  # pragma: no cover
            raise RuntimeError(f"camera lens/sensor ratio {ratio} != {lens_mm / sensor_mm}")
        cam_data.shift_x = 0.0
        cam_data.shift_y = 0.0
        cam_data.clip_start = max(cfg.range_m - 1000.0, 1e-3)
        cam_data.clip_end = cfg.range_m + 1000.0
        cam = bpy.data.objects.new("camera", cam_data)
        scene.collection.objects.link(cam)
        cam.location = (0.0, 0.0, cfg.range_m)
        cam.rotation_mode = "XYZ"
        cam.rotation_euler = (0.0, 0.0, 0.0)
        scene.camera = cam
        self._cam = cam

        # ---- sun
        sun_world = R_CAM_WORLD.T @ np.asarray(cfg.sun_direction_cam, dtype=float)
        sun_data = bpy.data.lights.new("sun", type="SUN")
        sun_data.energy = SUN_IRRADIANCE_W_M2
        sun_data.angle = math.radians(SUN_ANGLE_DEG)
        sun_data.color = (1.0, 1.0, 1.0)
        sun = bpy.data.objects.new("sun", sun_data)
        scene.collection.objects.link(sun)
        from mathutils import Matrix

        rot = _frame(sun_world, hint=(1.0, 0.0, 0.0))  # local +Z -> toward the sun
        sun.matrix_world = Matrix(
            [list(rot[0]) + [0.0], list(rot[1]) + [0.0], list(rot[2]) + [0.0],
             [0.0, 0.0, 0.0, 1.0]]
        )
        self._sun_world = sun_world

        # ---- world: black
        world = bpy.data.worlds.new("black")
        world.color = (0.0, 0.0, 0.0)
        bg = next((n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeBackground"),
                  None)
        if bg is not None:
            bg.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
            bg.inputs["Strength"].default_value = 0.0
        scene.world = world

        # ---- render settings
        r = scene.render
        r.engine = "CYCLES"
        r.resolution_x, r.resolution_y = cfg.resolution
        r.resolution_percentage = 100
        r.pixel_aspect_x = r.pixel_aspect_y = 1.0
        r.use_border = False
        r.use_persistent_data = True
        r.use_compositing = False
        r.use_sequencer = False
        r.film_transparent = False
        r.use_file_extension = True
        if cfg.threads > 0:
            r.threads_mode = "FIXED"
            r.threads = cfg.threads
        else:
            r.threads_mode = "AUTO"
        im = r.image_settings
        im.file_format = "OPEN_EXR"
        im.color_mode = "RGB"
        im.color_depth = "32"
        im.exr_codec = "NONE"
        scene.view_settings.view_transform = "Standard"
        scene.view_settings.look = "None"
        scene.view_settings.exposure = 0.0
        scene.view_settings.gamma = 1.0
        c = scene.cycles
        c.device = "CPU"
        c.samples = cfg.samples
        c.use_adaptive_sampling = False
        c.use_denoising = False
        c.use_preview_denoising = False
        for vl in scene.view_layers:
            vl.cycles.use_denoising = False
            vl.cycles.denoising_store_passes = False
        c.seed = cfg.seed
        c.use_animated_seed = False
        c.pixel_filter_type = "BOX"
        c.filter_width = 1.0
        for k, v in _BOUNCES.items():
            setattr(c, k, v)
        c.caustics_reflective = False
        c.caustics_refractive = False
        c.blur_glossy = 1.0
        c.sample_clamp_direct = 0.0
        c.sample_clamp_indirect = 0.0
        c.film_exposure = 1.0
        c.use_light_tree = True
        c.use_guiding = False
        scene.frame_set(1)

        self._build_s = time.perf_counter() - t0
        self._info = self._collect_info(source)
        _ACTIVE = self

    def _build_iss_mesh(self):
        import bpy

        verts, faces, mats, smooth = iss_geometry()
        mesh = bpy.data.meshes.new("iss")
        mesh.from_pydata([tuple(v) for v in verts], [], faces)
        mesh.polygons.foreach_set("material_index", mats.astype(np.int32))
        mesh.polygons.foreach_set("use_smooth", smooth.astype(bool))
        for name, params in ISS_MATERIALS.items():
            mesh.materials.append(_principled(name, params))
        mesh.validate()
        return mesh

    def _import_user_mesh(self, path: Path):
        """Import a user model and join its mesh objects into one mesh (body frame)."""
        import bmesh
        import bpy
        from mathutils import Matrix

        ext = path.suffix.lower()
        before = set(bpy.data.objects)
        post = Matrix.Identity(4)
        if ext == ".obj":
            bpy.ops.wm.obj_import(filepath=str(path), forward_axis="Y", up_axis="Z")
        elif ext in (".glb", ".gltf"):
            bpy.ops.import_scene.gltf(filepath=str(path))
            # Undo the importer's +Y-up -> +Z-up conversion (x, y, z) <- (x, -z, y).
            post = Matrix(((1, 0, 0, 0), (0, 0, 1, 0), (0, -1, 0, 0), (0, 0, 0, 1)))
        elif ext == ".blend":
            with bpy.data.libraries.load(str(path), link=False) as (src, dst):
                dst.objects = list(src.objects)
            coll = bpy.data.collections.new("rso_import")
            bpy.context.scene.collection.children.link(coll)
            for o in dst.objects:
                if o is not None:
                    coll.objects.link(o)
        else:  # pragma: no cover - _model_path already refused it
            raise SpecError("object.model", str(path), "allowed: " + ", ".join(MODEL_EXTENSIONS))
        imported = [o for o in bpy.data.objects if o not in before]
        depsgraph = bpy.context.evaluated_depsgraph_get()
        depsgraph.update()
        bm = bmesh.new()
        materials: list = []
        default_mat = None
        for o in imported:
            if o.type != "MESH" or o.hide_render:
                continue
            ev = o.evaluated_get(depsgraph)
            m = bpy.data.meshes.new_from_object(ev, preserve_all_data_layers=True,
                                                depsgraph=depsgraph)
            m.transform(post @ o.matrix_world)
            if o.matrix_world.determinant() * post.determinant() < 0:
                m.flip_normals()
            slots = [s.material for s in o.material_slots]
            mapping = []
            for mat in slots or [None]:
                if mat is None:
                    if default_mat is None:
                        default_mat = _principled("rsobench_default", _DEFAULT_MATERIAL)
                    mat = default_mat
                if mat not in materials:
                    materials.append(mat)
                mapping.append(materials.index(mat))
            n0 = len(bm.faces)
            bm.from_mesh(m)
            bm.faces.ensure_lookup_table()
            for i in range(n0, len(bm.faces)):
                f = bm.faces[i]
                f.material_index = mapping[min(f.material_index, len(mapping) - 1)]
            bpy.data.meshes.remove(m)
        if len(bm.faces) == 0:
            bm.free()
            raise SpecError("object.model", str(path),
                            "a model file with at least one mesh object with faces")
        mesh = bpy.data.meshes.new("user_model")
        bm.to_mesh(mesh)
        bm.free()
        for mat in materials:
            mesh.materials.append(mat)
        # Remove everything the import brought (objects, cameras, lights, empties...).
        for o in list(bpy.data.objects):
            bpy.data.objects.remove(o, do_unlink=True)
        for coll in list(bpy.data.collections):
            bpy.data.collections.remove(coll)
        for blocks in (bpy.data.cameras, bpy.data.lights):
            for b in list(blocks):
                blocks.remove(b)
        for m in list(bpy.data.meshes):
            if m is not mesh and m.users == 0:
                bpy.data.meshes.remove(m)
        return mesh

    def _collect_info(self, source: str) -> dict[str, Any]:
        import bpy

        cfg = self.config
        mesh = self._obj.data
        mesh.calc_loop_triangles()
        n = len(mesh.vertices)
        co = np.empty(n * 3, dtype=np.float64)
        mesh.vertices.foreach_get("co", co)
        co = co.reshape(n, 3)
        lo = co.min(axis=0) if n else np.zeros(3)
        hi = co.max(axis=0) if n else np.zeros(3)
        scene = bpy.context.scene
        c = scene.cycles
        cam = self._cam.data
        return {
            "model": cfg.model,
            "model_source": source,
            "model_scale": cfg.model_scale,
            "triangles": len(mesh.loop_triangles),
            "vertices": n,
            "polygons": len(mesh.polygons),
            "bbox_min_m": [round(float(v), 6) for v in lo],
            "bbox_max_m": [round(float(v), 6) for v in hi],
            "bbox_size_m": [round(float(v), 6) for v in hi - lo],
            "materials": [_material_summary(m) for m in mesh.materials],
            "blender_version": bpy.app.version_string,
            "body_frame": (
                "ISS: x along the module stack toward Harmony (ram), y along the truss "
                "toward starboard, z = x cross y (nadir); origin at the S0 truss centre"
                if cfg.model == "iss" else
                "the model file's own coordinates times model_scale (see rsobench.sim.scene)"
            ),
            "R_cam_world": R_CAM_WORLD.tolist(),
            "t_cam": [0.0, 0.0, cfg.range_m],
            "camera": {
                "type": cam.type,
                "lens_mm": cam.lens,
                "sensor_fit": cam.sensor_fit,
                "sensor_width_mm": cam.sensor_width,
                "clip_start_m": cam.clip_start,
                "clip_end_m": cam.clip_end,
                "location_m": list(self._cam.location),
                "K": intrinsics(cfg).tolist(),
            },
            "sun": {
                "strength_w_m2": SUN_IRRADIANCE_W_M2,
                "angle_deg": SUN_ANGLE_DEG,
                "direction_cam": list(cfg.sun_direction_cam),
                "direction_world": [float(v) for v in self._sun_world],
            },
            "render": {
                "engine": scene.render.engine,
                "device": c.device,
                "resolution": [scene.render.resolution_x, scene.render.resolution_y],
                "samples": c.samples,
                "seed": c.seed,
                "use_animated_seed": c.use_animated_seed,
                "use_adaptive_sampling": c.use_adaptive_sampling,
                "use_denoising": c.use_denoising,
                "pixel_filter_type": c.pixel_filter_type,
                "filter_width_px": c.filter_width,
                "bounces": {k: getattr(c, k) for k in _BOUNCES},
                "caustics_reflective": c.caustics_reflective,
                "caustics_refractive": c.caustics_refractive,
                "blur_glossy": c.blur_glossy,
                "sample_clamp_direct": c.sample_clamp_direct,
                "sample_clamp_indirect": c.sample_clamp_indirect,
                "threads_mode": scene.render.threads_mode,
                "threads": cfg.threads,
                "use_persistent_data": scene.render.use_persistent_data,
                "output": "OpenEXR float32 RGB, scene-linear, channels averaged",
                "photometric_scale": f"linear * exposure * pi / {SUN_IRRADIANCE_W_M2:g}",
                "exposure": cfg.exposure,
                "bvh_keeper": {"scale": _KEEPER_SCALE, "location_m": list(_KEEPER_LOCATION),
                               "visibility": "shadow rays only"},
            },
        }

    # ---------------------------------------------------------------- use
    def render(self, euler_xyz: tuple[float, float, float]) -> np.ndarray:
        """Render at body->world rotation ``from_euler('xyz', euler_xyz)`` (radians).

        Returns a (height, width) float32, C-contiguous array, top row first, on the
        photometric scale (see the module docstring).
        """
        with _LOCK:
            return self._render(euler_xyz)

    def _render(self, euler_xyz) -> np.ndarray:
        import bpy

        if self._closed:
            raise RuntimeError("SceneRenderer.render called after close()")
        e = tuple(float(v) for v in euler_xyz)
        if len(e) != 3 or not all(math.isfinite(v) for v in e):
            raise ValueError(f"euler_xyz must be three finite angles in radians, got {euler_xyz!r}")
        if _ACTIVE is not self:
            self._build()
        self._obj.rotation_euler = e
        scene = bpy.context.scene
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._frames += 1
        path = self.workdir / f"rsobench_scene_{os.getpid()}_{id(self):x}_{self._frames}.exr"
        try:
            # Render, then save the result with the scene's EXR settings (the same file
            # as write_still=True gives, without a "Saved: ..." line on stdout per frame).
            bpy.ops.render.render(write_still=False)
            result = next(im for im in bpy.data.images if im.type == "RENDER_RESULT")
            result.save_render(str(path), scene=scene)
            rgb = _read_exr_rgb(path)
        finally:
            try:
                path.unlink()
            except FileNotFoundError:
                pass
        h_expect = self.config.resolution[1]
        w_expect = self.config.resolution[0]
        if rgb.shape[:2] != (h_expect, w_expect):
            raise RuntimeError(f"Blender wrote {rgb.shape[:2]}, expected {(h_expect, w_expect)}")
        scale = self.config.exposure * math.pi / SUN_IRRADIANCE_W_M2
        img = rgb.astype(np.float64).mean(axis=2) * scale
        return np.ascontiguousarray(img, dtype=np.float32)

    def model_info(self) -> dict[str, Any]:
        """JSON-able facts about the model and the render settings, for the manifest."""
        import copy

        return copy.deepcopy(self._info)

    def close(self) -> None:
        """Drop the scene (factory-reset Blender if this renderer owns it)."""
        global _ACTIVE, _CACHED
        with _LOCK:
            if self._closed:
                return
            self._closed = True
            if _CACHED is self:
                _CACHED = None
            if _ACTIVE is self:
                _ACTIVE = None
                import bpy

                bpy.ops.wm.read_factory_settings(use_empty=True)

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    @property
    def object(self):
        """The Blender mesh object that :meth:`render` rotates (for benchmarks, debugging).

        Only valid while this renderer's scene is the live one (no other renderer built
        since); :meth:`render` takes care of that, direct bpy use does not.
        """
        return self._obj

    @property
    def build_seconds(self) -> float:
        """Wall time of the last scene build (kept out of :meth:`model_info`)."""
        return self._build_s

    def __enter__(self) -> "SceneRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _read_exr_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) float32 from an RGB OpenEXR file, top row first."""
    import OpenEXR

    with OpenEXR.File(str(path)) as f:
        ch = f.channels()
        if "RGB" in ch:
            rgb = np.array(ch["RGB"].pixels, dtype=np.float32)
        else:
            rgb = np.stack([np.asarray(ch[k].pixels, dtype=np.float32) for k in "RGB"], axis=-1)
    return rgb


def _import_bpy():
    """Import ``bpy``, guarding against a ``sys.path`` inherited from a parent that imported it.

    Importing bpy appends Blender's script folders to ``sys.path``; dask's spawned worker
    processes inherit that path with those folders ahead of site-packages, and Blender's
    ``scripts/modules`` holds a pure-Python ``bpy`` package that then shadows the real
    module ("No module named '_bpy'"). Dropping those entries before the first import
    lets bpy add them back in its own order.
    """
    if "bpy" not in sys.modules:
        marker = os.sep + "bpy" + os.sep
        sys.path[:] = [p for p in sys.path if not (marker in p and os.sep + "scripts" in p)]
    import bpy

    return bpy


def get_renderer(config: SceneConfig, workdir: str | Path) -> SceneRenderer:
    """Per-process renderer: the live one if its config equals ``config``, else a new one.

    Used by worker processes so that each keeps one Blender scene for its life. A cached
    renderer is reused whatever ``workdir`` says (its scratch folder is switched to it).
    """
    global _CACHED
    with _LOCK:
        if _CACHED is not None and not _CACHED.closed and _CACHED.config == config:
            if Path(workdir) != _CACHED.workdir:
                _CACHED.workdir = Path(workdir)
            return _CACHED
        if _CACHED is not None:
            _CACHED.close()
        _CACHED = SceneRenderer(config, workdir)
        return _CACHED
