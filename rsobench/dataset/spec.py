"""Dataset specs: frozen dataclasses loaded from TOML.

A spec says everything that determines a dataset: the object, the orientation set, the
telescope and camera, the observer, the orbit and time, the render settings and the
splits. Loading validates every field; each error names the field, the value and what
is allowed, and unknown keys are rejected.

A dataset's identity is ``name`` + semantic ``version`` + the sha256 of the canonical
(sorted-key JSON) resolved spec, see :meth:`DatasetSpec.sha256`.
"""

from __future__ import annotations

import dataclasses
import os
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from ..config import build_dataclass, coerce, dataclass_kwargs, load_toml
from ..errors import SpecError, require
from ..files import canonical_sha256, sha256_file
from ..sim.degrade import SensorModel
from ..sim.models import PROCEDURAL_MODELS
from ..sim.orientations import OrientationSpec, SplitSpec
from ..sim.stars import StarFieldSpec

SPEC_SCHEMA_VERSION = 1
PROCEDURAL_ISS = "iss"
MODEL_SUFFIXES = (".blend", ".glb", ".gltf", ".obj")
_NAME_RE = re.compile(r"^[a-z0-9][a-z0-9._-]*$")
_SEMVER_RE = re.compile(r"^(0|[1-9]\d*)\.(0|[1-9]\d*)\.(0|[1-9]\d*)$")




def _positive(field_name: str, value: float) -> None:
    require(value > 0, field_name, value, "must be > 0")


@dataclass(frozen=True)
class ObjectSpec:
    """The rendered object.

    ``model`` is a procedural model (``"iss"``, the station; ``"sl16"``, an SL-16 rocket
    body: :mod:`rsobench.sim.models`), or a path to a ``.blend``, ``.glb``, ``.gltf`` or
    ``.obj`` file (relative paths are taken from the spec file's folder). ``scale`` is
    metres per model unit. The model's own axes are its body frame.
    """

    model: str = PROCEDURAL_ISS
    scale: float = 1.0

    def validate(self, base_dir: Path) -> None:
        _positive("object.scale", self.scale)
        if self.model in PROCEDURAL_MODELS:
            return
        path = self.model_path(base_dir)
        require(path.suffix.lower() in MODEL_SUFFIXES, "object.model", self.model,
               f"{' or '.join(repr(m) for m in PROCEDURAL_MODELS)} (procedural) or a model file ending in "
               f"{', '.join(MODEL_SUFFIXES)}")
        require(path.is_file(), "object.model", self.model, f"no such file: {path}")

    def model_path(self, base_dir: Path) -> Path:
        """Absolute path of a user model file (relative paths start at ``base_dir``)."""
        path = Path(self.model).expanduser()
        return path if path.is_absolute() else (base_dir / path).resolve()


@dataclass(frozen=True)
class TelescopeSpec:
    """Telescope and camera. The effective pixel is ``pixel_size_um * binning``."""

    aperture_m: float = 0.5
    focal_length_m: float = 8.0
    pixel_size_um: float = 2.9
    sensor_px: tuple[int, int] = (1920, 1080)
    binning: int = 8

    def validate(self) -> None:
        for name in ("aperture_m", "focal_length_m", "pixel_size_um"):
            _positive(f"telescope.{name}", getattr(self, name))
        require(all(n > 0 for n in self.sensor_px), "telescope.sensor_px", list(self.sensor_px),
               "[width, height], positive integers")
        require(1 <= self.binning <= 64, "telescope.binning", self.binning, "an integer from 1 to 64")
        for n, axis in zip(self.sensor_px, ("width", "height")):
            require(n // self.binning >= 8, "telescope.binning", self.binning,
                   f"must leave at least 8 binned pixels across the sensor {axis} ({n} px)")

    @property
    def pixel_pitch_um(self) -> float:
        """Effective (binned) pixel size in micrometres."""
        return self.pixel_size_um * self.binning

    @property
    def binned_px(self) -> tuple[int, int]:
        """Sensor size in binned pixels (width, height)."""
        return (self.sensor_px[0] // self.binning, self.sensor_px[1] // self.binning)


@dataclass(frozen=True)
class ObserverSpec:
    """Ground observer: geodetic WGS84 latitude, longitude (east positive), altitude."""

    latitude_deg: float = 51.50
    longitude_deg: float = -2.55
    altitude_m: float = 60.0

    def validate(self) -> None:
        require(-90 <= self.latitude_deg <= 90, "observer.latitude_deg", self.latitude_deg,
               "degrees from -90 to 90")
        require(-180 <= self.longitude_deg <= 360, "observer.longitude_deg", self.longitude_deg,
               "degrees from -180 to 360 (east positive)")
        require(-500 <= self.altitude_m <= 9000, "observer.altitude_m", self.altitude_m,
               "metres from -500 to 9000")


@dataclass(frozen=True)
class OrbitSpec:
    """The object's orbit (a TLE) and the moment of observation.

    ``time = "auto"`` picks the highest-elevation moment within ``search_days`` after the
    TLE epoch at which the object is above ``min_elevation_deg``, sunlit, and the
    observer's sun is below ``max_sun_elevation_deg``. Otherwise ``time`` is an ISO 8601
    UTC time (e.g. ``"2008-09-21T04:12:00Z"``).
    """

    tle: tuple[str, str] = ("", "")
    time: str = "auto"
    search_days: float = 3.0
    min_elevation_deg: float = 10.0
    max_sun_elevation_deg: float = -6.0

    def validate(self) -> None:
        from ..sim.geometry import parse_tle

        parse_tle(*self.tle)
        if self.time != "auto":
            parse_utc(self.time, "orbit.time")
        require(0 < self.search_days <= 30, "orbit.search_days", self.search_days,
               "days, more than 0 and at most 30")
        require(0 <= self.min_elevation_deg < 90, "orbit.min_elevation_deg",
               self.min_elevation_deg, "degrees from 0 to below 90")
        require(-90 <= self.max_sun_elevation_deg <= 90, "orbit.max_sun_elevation_deg",
               self.max_sun_elevation_deg, "degrees from -90 to 90")


DUPLICATE_POLICIES = ("each", "once")    # render.duplicates


@dataclass(frozen=True)
class RenderSpec:
    """Cycles settings and the photometric scale.

    ``resolution`` is the read-out region in binned pixels (default: the whole binned
    sensor), centred on the optical axis. ``exposure`` is the value on the photometric
    scale (1.0 = sensor full scale) that a white Lambertian plate facing the sun gets.
    ``duplicates`` says how samples that share a rotation (an Euler grid's gimbal
    duplicates) get their clean image: ``"each"`` renders every sample (copies then differ
    by Monte Carlo noise alone), ``"once"`` renders each distinct rotation once and gives
    its other samples the same file; each sample is still degraded with its own noise.

    Sampling: ``samples`` per pixel, all of them when ``adaptive_threshold`` is 0 (fixed
    sampling); with a threshold above 0, Cycles' adaptive sampling gives each pixel at least
    ``adaptive_min_samples`` and stops it once its estimated noise is below the threshold,
    ``samples`` being the most any pixel gets (the samples go to the sun glints, where the
    render noise is: ``benchmarks/bench_render_noise.py`` measures what a setting leaves).
    """

    samples: int = 64
    seed: int = 0
    exposure: float = 0.5
    resolution: tuple[int, int] | None = None
    duplicates: str = "each"
    adaptive_threshold: float = 0.0
    adaptive_min_samples: int = 0

    def validate(self, telescope: TelescopeSpec) -> None:
        require(1 <= self.samples <= 65536, "render.samples", self.samples,
               "an integer from 1 to 65536")
        require(0 <= self.seed < 2**31, "render.seed", self.seed, "an integer from 0 to 2**31-1")
        require(0 < self.exposure <= 100, "render.exposure", self.exposure,
               "a number above 0 and at most 100 (1.0 = sensor full scale)")
        require(0 <= self.adaptive_threshold < 1, "render.adaptive_threshold", self.adaptive_threshold,
               "a number from 0 (fixed sampling: every pixel gets render.samples) to below 1 (Cycles' noise "
               "threshold, e.g. 0.01)")
        require(0 <= self.adaptive_min_samples <= self.samples, "render.adaptive_min_samples",
               self.adaptive_min_samples, f"an integer from 0 (Cycles' automatic choice) to render.samples "
               f"({self.samples})")
        require(self.adaptive_min_samples == 0 or self.adaptive_threshold > 0, "render.adaptive_min_samples",
               self.adaptive_min_samples, "0 unless render.adaptive_threshold is above 0 (adaptive sampling on)")
        require(self.duplicates in DUPLICATE_POLICIES, "render.duplicates", self.duplicates,
               f"one of {', '.join(map(repr, DUPLICATE_POLICIES))} (render every sample, or each distinct "
               "rotation once)")
        if self.resolution is not None:
            w, h = self.resolution
            bw, bh = telescope.binned_px
            require(8 <= w <= bw and 8 <= h <= bh, "render.resolution", list(self.resolution),
                   f"[width, height] from 8 up to the binned sensor {bw} x {bh} "
                   "(telescope.sensor_px / telescope.binning)")


# Star-field fields that come from [telescope], not from a condition's [stars] table.
_TELESCOPE_STAR_FIELDS = ("aperture_m", "focal_length_m", "pixel_pitch_um")
DEFAULT_CONDITION = "nominal"


@dataclass(frozen=True)
class ConditionSpec:
    """One named degradation condition: its PSF, halo, bloom and sensor.

    The PSF is the ePSF built (Anderson's method, photutils) from star frames simulated
    with ``stars`` (the telescope's aperture, focal length and pixel pitch are filled in
    from ``[telescope]``), or the kernel in ``psf_file``, an ePSF FITS as written by
    ``rsobench psf build``.

    ``psf_fwhm_arcsec`` is the ePSF FWHM the condition stands for (a site's seeing
    statistics, say) and ``source`` says where its figures come from: the generator
    measures the built ePSF against the first and the dataset card prints both.
    """

    name: str = DEFAULT_CONDITION
    psf_file: str | None = None
    epsf_oversampling: int = 2
    epsf_max_iters: int = 10
    kernel_px: int = 25
    psf_fwhm_arcsec: float | None = None
    source: str = ""
    sensor: SensorModel = field(default_factory=SensorModel)
    stars: StarFieldSpec = field(default_factory=StarFieldSpec)

    def validate(self, base_dir: Path) -> None:
        prefix = f"conditions.{self.name}"
        require(bool(_NAME_RE.match(self.name)), "conditions", self.name,
               "condition names of lower-case letters, digits, '.', '_' and '-'")
        require(self.epsf_oversampling in (1, 2, 3, 4), f"{prefix}.epsf_oversampling", self.epsf_oversampling,
               "1, 2, 3 or 4 (2 rebuilt a known PSF best here)")
        require(1 <= self.epsf_max_iters <= 100, f"{prefix}.epsf_max_iters", self.epsf_max_iters,
               "an integer from 1 to 100")
        require(self.kernel_px % 2 == 1 and 3 <= self.kernel_px <= 101, f"{prefix}.kernel_px", self.kernel_px,
               "an odd integer from 3 to 101")
        if self.psf_fwhm_arcsec is not None:
            require(0 < self.psf_fwhm_arcsec <= 60, f"{prefix}.psf_fwhm_arcsec", self.psf_fwhm_arcsec,
                   "arcsec, above 0 and at most 60")
        self.sensor.validate(prefix)
        if self.psf_file is not None:
            path = self.psf_path(base_dir)
            require(path.is_file(), f"{prefix}.psf_file", self.psf_file, f"no such file: {path}")
            return
        try:
            self.stars.validate()
        except SpecError as exc:
            raise SpecError(f"{prefix}.stars.{exc.field.removeprefix('psf.')}", exc.value, exc.allowed) from None

    def psf_path(self, base_dir: Path) -> Path | None:
        """Absolute path of ``psf_file`` (relative paths start at ``base_dir``)."""
        if self.psf_file is None:
            return None
        path = Path(self.psf_file).expanduser()
        return path if path.is_absolute() else (base_dir / path).resolve()


@dataclass(frozen=True)
class DatasetSpec:
    """A whole dataset spec. Build it with :func:`load_spec` or :func:`spec_from_dict`."""

    name: str
    version: str
    seed: int
    description: str = ""
    object: ObjectSpec = field(default_factory=ObjectSpec)
    orientations: OrientationSpec = field(default_factory=OrientationSpec)
    telescope: TelescopeSpec = field(default_factory=TelescopeSpec)
    observer: ObserverSpec = field(default_factory=ObserverSpec)
    orbit: OrbitSpec = field(default_factory=OrbitSpec)
    render: RenderSpec = field(default_factory=RenderSpec)
    splits: SplitSpec = field(default_factory=SplitSpec)
    conditions: tuple[ConditionSpec, ...] = (ConditionSpec(),)
    base_dir: Path = field(default=Path("."), compare=False, repr=False)

    @property
    def dataset_id(self) -> str:
        """Folder name of the dataset: ``<name>-<version>``."""
        return f"{self.name}-{self.version}"

    @property
    def resolution(self) -> tuple[int, int]:
        """Image size (width, height) in pixels."""
        return self.render.resolution or self.telescope.binned_px

    @property
    def model_path(self) -> Path | None:
        """Absolute path of the user's model file, or None for a procedural model."""
        if self.object.model in PROCEDURAL_MODELS:
            return None
        return self.object.model_path(self.base_dir)

    def resolved(self) -> dict:
        """The resolved spec as plain JSON-able data (defaults filled in).

        A user model is recorded by the path as written and the sha256 of its bytes, so
        the hash changes when the file does and not when the folder moves.
        """
        data = {"spec_schema_version": SPEC_SCHEMA_VERSION}
        for f in dataclasses.fields(self):
            if f.name == "base_dir":
                continue
            value = getattr(self, f.name)
            data[f.name] = _plain(dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value)
        data["render"]["resolution"] = list(self.resolution)
        for key, default in _ADDED_RENDER_FIELDS.items():     # added after schema 1: hashes stay
            if data["render"][key] == default:
                del data["render"][key]
        data["conditions"] = {c.name: self.resolved_condition(c) for c in self.conditions}
        if self.model_path is not None:
            data["object"]["model_sha256"] = sha256_file(self.model_path)
        return data

    def star_field(self, condition: ConditionSpec) -> StarFieldSpec:
        """A condition's star-field simulation with the telescope's optics filled in."""
        return dataclasses.replace(condition.stars, aperture_m=self.telescope.aperture_m,
                                   focal_length_m=self.telescope.focal_length_m,
                                   pixel_pitch_um=self.telescope.pixel_pitch_um)

    def resolved_condition(self, condition: ConditionSpec) -> dict:
        """A condition as plain data; a ``psf_file`` enters by its sha256, stars by their values.

        Fields added after spec schema 1 enter only when they differ from their default, so
        that the hashes of earlier datasets stay as they were.
        """
        data = _plain(dataclasses.asdict(condition))
        data.pop("name")
        for table, defaults in ((data, _ADDED_CONDITION_FIELDS), (data["sensor"], _ADDED_SENSOR_FIELDS)):
            for key, default in defaults.items():
                if table[key] == default:
                    del table[key]
        if condition.psf_file is not None:
            data["psf_sha256"] = sha256_file(condition.psf_path(self.base_dir))
            data.pop("stars")
        else:
            data["stars"] = _plain(dataclasses.asdict(self.star_field(condition)))
            for key, default in _ADDED_STAR_FIELDS.items():
                if data["stars"][key] == default:
                    del data["stars"][key]
        return data

    def condition(self, name: str) -> ConditionSpec:
        """The condition of that name."""
        for c in self.conditions:
            if c.name == name:
                return c
        raise SpecError("--condition", name, f"one of {', '.join(c.name for c in self.conditions)}")

    def sha256(self) -> str:
        """sha256 of the canonical (sorted-key, compact) JSON of :meth:`resolved`."""
        return canonical_sha256(self.resolved())

    def render_sha256(self) -> str:
        """sha256 of the parts that determine the clean renders (not splits or metadata)."""
        data = self.resolved()
        keep = ("spec_schema_version", "object", "orientations", "telescope", "observer", "orbit", "render")
        subset = {k: data[k] for k in keep}
        subset["seed"] = data["seed"] if self.orientations.kind == "uniform" else None
        return canonical_sha256(subset)


def parse_utc(text: str, field_name: str) -> datetime:
    """Parse an ISO 8601 UTC time; naive times are taken as UTC."""
    try:
        moment = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except (TypeError, ValueError):
        raise SpecError(field_name, text, "'auto' or an ISO 8601 UTC time such as '2008-09-21T04:12:00Z'") from None
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=timezone.utc)
    return moment.astimezone(timezone.utc)


def _plain(value):
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


# -- loading ---------------------------------------------------------------------------

_SECTIONS = {
    "object": ObjectSpec,
    "orientations": OrientationSpec,
    "telescope": TelescopeSpec,
    "observer": ObserverSpec,
    "orbit": OrbitSpec,
    "render": RenderSpec,
    "splits": SplitSpec,
}
_TOP_LEVEL = {"name": str, "version": str, "seed": int, "description": str}
_CONDITION_KEYS = ("psf_file", "epsf_oversampling", "epsf_max_iters", "kernel_px", "psf_fwhm_arcsec", "source")
# Fields added after spec schema 1, with their defaults (left out of the hash at the default).
_ADDED_CONDITION_FIELDS = {"psf_fwhm_arcsec": None, "source": ""}
_ADDED_SENSOR_FIELDS = {"signal_scale": 1.0}
_ADDED_STAR_FIELDS = {"psf_model": "screens"}
_ADDED_RENDER_FIELDS = {"duplicates": "each", "adaptive_threshold": 0.0, "adaptive_min_samples": 0}


def load_spec(path: str | Path) -> DatasetSpec:
    """Load and validate a dataset spec from a TOML file.

    Raises
    ------
    SpecError
        For a missing file, bad TOML, an unknown key or a value that is not allowed.
    """
    path = Path(path)
    data = load_toml(path, "spec", "path of an existing TOML spec file (see datasets/)")
    return spec_from_dict(data, base_dir=path.parent.resolve())


def spec_from_dict(data: dict, base_dir: Path = Path(".")) -> DatasetSpec:
    """Build and validate a :class:`DatasetSpec` from parsed TOML data."""
    allowed = sorted(set(_TOP_LEVEL) | set(_SECTIONS) | {"conditions"})
    for key in data:
        require(key in allowed, key, data[key], f"unknown key; allowed top-level keys: {', '.join(allowed)}")
    kwargs = {}
    for key, kind in _TOP_LEVEL.items():
        if key in data:
            kwargs[key] = coerce(key, data[key], kind)
        elif key != "description":
            raise SpecError(key, None, f"required ({kind.__name__})")
    for key, cls in _SECTIONS.items():
        table = data.get(key, {})
        require(isinstance(table, dict), key, table, "a TOML table")
        if key == "orientations":
            table = _orientation_steps(table)
        kwargs[key] = build_dataclass(cls, key, table)
    kwargs["conditions"] = _build_conditions(data.get("conditions", {DEFAULT_CONDITION: {}}))
    spec = DatasetSpec(base_dir=base_dir, **kwargs)
    require(bool(_NAME_RE.match(spec.name)), "name", spec.name,
           "lower-case letters, digits, '.', '_' and '-', starting with a letter or digit")
    require(bool(_SEMVER_RE.match(spec.version)), "version", spec.version,
           "a semantic version MAJOR.MINOR.PATCH such as '1.0.0'")
    require(0 <= spec.seed < 2**63, "seed", spec.seed, "an integer from 0 to 2**63-1")
    spec.object.validate(base_dir)
    spec.orientations.validate()
    spec.telescope.validate()
    spec.observer.validate()
    spec.orbit.validate()
    spec.render.validate(spec.telescope)
    spec.splits.validate()
    for condition in spec.conditions:
        condition.validate(base_dir)
    return spec


def _build_conditions(tables) -> tuple[ConditionSpec, ...]:
    require(isinstance(tables, dict) and len(tables) > 0, "conditions", tables,
           "one or more tables [conditions.<name>]")
    sensor_keys = [f.name for f in dataclasses.fields(SensorModel)]
    star_keys = [f.name for f in dataclasses.fields(StarFieldSpec) if f.name not in _TELESCOPE_STAR_FIELDS]
    conditions = []
    for name, table in tables.items():
        prefix = f"conditions.{name}"
        require(isinstance(table, dict), prefix, table, "a TOML table")
        table = dict(table)
        stars = table.pop("stars", {})
        require(isinstance(stars, dict), f"{prefix}.stars", stars, "a TOML table")
        allowed = [*_CONDITION_KEYS, *sensor_keys, "stars"]
        for key in table:
            require(key in allowed, f"{prefix}.{key}", table[key],
                   f"unknown key; allowed keys in [{prefix}]: {', '.join(allowed)}")
        own = {k: v for k, v in table.items() if k in _CONDITION_KEYS}
        sensor = {k: v for k, v in table.items() if k in sensor_keys}
        for key in stars:
            require(key in star_keys, f"{prefix}.stars.{key}", stars[key],
                   f"unknown key; allowed keys in [{prefix}.stars]: {', '.join(star_keys)}"
                   + ("; the optics come from [telescope]" if key in _TELESCOPE_STAR_FIELDS else ""))
        conditions.append(ConditionSpec(
            name=name,
            **dataclass_kwargs(ConditionSpec, prefix, own, only=_CONDITION_KEYS),
            sensor=build_dataclass(SensorModel, prefix, sensor),
            stars=build_dataclass(StarFieldSpec, f"{prefix}.stars", stars),
        ))
    return tuple(conditions)


def _orientation_steps(table: dict) -> dict:
    """``orientations.steps`` may be one integer for all three axes: make it a list of three."""
    steps = table.get("steps")
    if isinstance(steps, int) and not isinstance(steps, bool):
        return {**table, "steps": [steps] * 3}
    return table


def spec_search_path() -> list[Path]:
    """Folders searched for ``<name>.toml`` before the shipped specs, when ``--spec`` is a name.

    The folders in ``$RSOBENCH_SPECS`` (separated by ``os.pathsep``), then ``./datasets``.
    """
    folders = [Path(p) for p in os.environ.get("RSOBENCH_SPECS", "").split(os.pathsep) if p]
    folders.append(Path.cwd() / "datasets")
    return folders


def find_spec(name_or_path: str) -> Path:
    """Resolve ``--spec``: a TOML file path, or a spec name (``iss-small``).

    A name is looked up in :func:`spec_search_path`, then among the shipped specs.

    Raises
    ------
    SpecError
        When it is neither a file nor a known name; the error lists the names.
    """
    from ..config import shipped_file, shipped_names

    path = Path(name_or_path)
    if path.is_file():
        return path
    for folder in spec_search_path():
        candidate = folder / f"{name_or_path}.toml"
        if candidate.is_file():
            return candidate
    shipped = shipped_names("datasets")
    if name_or_path in shipped:
        return shipped_file("datasets", name_or_path)
    found = {p.stem for f in spec_search_path() if f.is_dir() for p in f.glob("*.toml")}
    names = sorted(found | set(shipped))
    raise SpecError("--spec", name_or_path, f"a TOML file or a shipped spec name ({', '.join(names) or 'none found'})")
