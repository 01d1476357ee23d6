"""Scene and render: the only module of rsobench that imports ``bpy`` (Blender 5.0).

``bpy`` (and ``bmesh``/``mathutils``) are imported lazily, inside the functions that need
them, so that ``import rsobench.sim.scene`` is cheap and works in processes that never render
(the procedural models, :mod:`rsobench.sim.models`, are plain numpy).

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
    width 1 px, adaptive sampling as the config asks (off by default; with a threshold,
    each pixel gets from ``adaptive_min_samples`` to ``samples``), every denoiser off, fixed ``cycles.seed`` (not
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

from .models import PROCEDURAL_MODELS, axis_frame

__all__ = [
    "R_CAM_WORLD",
    "SUN_IRRADIANCE_W_M2",
    "SUN_ANGLE_DEG",
    "MODEL_EXTENSIONS",
    "SceneConfig",
    "SceneRenderer",
    "get_renderer",
    "intrinsics",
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
        A procedural model (``"iss"``, ``"sl16"``: :data:`rsobench.sim.models.PROCEDURAL_MODELS`),
        or the (absolute) path of a ``.blend``, ``.glb``, ``.gltf`` or ``.obj`` file.
    model_scale : float
        Metres per model unit (1.0 for the procedural models, built in metres).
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
        Cycles samples per pixel (the most a pixel gets when adaptive sampling is on).
    seed : int
        ``cycles.seed``.
    exposure : float
        Value that a white Lambertian plate facing the sun, seen face-on, reads.
    threads : int
        Cycles threads; 0 = all cores.
    adaptive_threshold : float
        Cycles' adaptive-sampling noise threshold; 0 = fixed sampling (every pixel gets
        ``samples``).
    adaptive_min_samples : int
        The fewest samples a pixel gets under adaptive sampling (0: Cycles' automatic choice).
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
    adaptive_threshold: float = 0.0
    adaptive_min_samples: int = 0

    def __post_init__(self) -> None:
        def bad(name: str, allowed: str) -> SpecError:
            return SpecError(f"SceneConfig.{name}", getattr(self, name), allowed)

        if not isinstance(self.model, (str, os.PathLike)) or not str(self.model):
            raise bad("model", '"iss", "sl16" or the path of a .blend, .glb, .gltf or .obj file')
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
        for name, lo in (("samples", 1), ("seed", 0), ("threads", 0), ("adaptive_min_samples", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < lo:
                raise bad(name, f"an integer >= {lo}")
            object.__setattr__(self, name, int(v))
        if self.seed > 2**31 - 1:
            raise bad("seed", "an integer in [0, 2**31 - 1]")
        t = self.adaptive_threshold
        if isinstance(t, bool) or not isinstance(t, (int, float, np.floating, np.integer)) or not 0 <= t < 1:
            raise bad("adaptive_threshold", "a number from 0 (fixed sampling) to below 1")
        object.__setattr__(self, "adaptive_threshold", float(t))
        if self.adaptive_min_samples > self.samples:
            raise bad("adaptive_min_samples", f"an integer from 0 to samples ({self.samples})")


def intrinsics(config: SceneConfig) -> np.ndarray:
    """Pinhole camera matrix K (3x3) of the render, pixel centres at integer + 0.5."""
    f_px = config.focal_length_m / (config.pixel_pitch_um * 1e-6)
    w, h = config.resolution
    return np.array([[f_px, 0.0, w / 2.0], [0.0, f_px, h / 2.0], [0.0, 0.0, 1.0]])


def _model_path(model: str) -> Path | None:
    """None for a procedural model, else the checked path of the user model."""
    if model in PROCEDURAL_MODELS:
        return None
    path = Path(model).expanduser()
    allowed = (
        " or ".join(f'"{name}"' for name in PROCEDURAL_MODELS) + " or the path of an existing model file with "
        "extension " + ", ".join(MODEL_EXTENSIONS)
    )
    if path.suffix.lower() not in MODEL_EXTENSIONS:
        raise SpecError("object.model", model, allowed)
    if not path.is_file():
        raise SpecError("object.model", model, allowed + " (file not found)")
    return path.resolve()


# --------------------------------------------------------------------------------------
# bpy side
# --------------------------------------------------------------------------------------

_DEFAULT_MATERIAL = dict(base_color=(0.8, 0.8, 0.8), metallic=0.0, roughness=0.5)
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
            mesh = self._build_procedural_mesh(cfg.model)
            source = f"procedural {cfg.model} (rsobench.sim.models.{PROCEDURAL_MODELS[cfg.model][0].__name__})"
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

        rot = axis_frame(sun_world, hint=(1.0, 0.0, 0.0))  # local +Z -> toward the sun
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
        c.use_adaptive_sampling = cfg.adaptive_threshold > 0
        c.adaptive_threshold = cfg.adaptive_threshold
        c.adaptive_min_samples = cfg.adaptive_min_samples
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

    def _build_procedural_mesh(self, name: str):
        import bpy

        geometry, materials, _ = PROCEDURAL_MODELS[name]
        verts, faces, mats, smooth = geometry()
        mesh = bpy.data.meshes.new(name)
        mesh.from_pydata([tuple(v) for v in verts], [], faces)
        mesh.polygons.foreach_set("material_index", mats.astype(np.int32))
        mesh.polygons.foreach_set("use_smooth", smooth.astype(bool))
        for material, params in materials.items():
            mesh.materials.append(_principled(material, params))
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
            "body_frame": (PROCEDURAL_MODELS[cfg.model][2] if cfg.model in PROCEDURAL_MODELS else
                           "the model file's own coordinates times model_scale (see rsobench.sim.scene)"),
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
                # only when on: the manifests of fixed-sampling datasets stay as they were
                **({"adaptive_threshold": c.adaptive_threshold, "adaptive_min_samples": c.adaptive_min_samples}
                   if c.use_adaptive_sampling else {}),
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
