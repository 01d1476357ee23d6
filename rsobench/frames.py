"""A user's own frames: reading and checking them, the photometric scale, the region of
interest, and writing what a method made of them (``rsobench restore``, ``rsobench pose``).

Reading (:func:`read_frame`)
    FITS (astropy: the first 2-D image HDU, with BZERO and BSCALE applied), or
    single-channel 8- or 16-bit PNG (Pillow) or TIFF (tifffile), told apart by their
    first bytes, not their names. A file that is none of these, an image without pixels,
    with NaN or infinite pixels or with one value everywhere, a PNG or TIFF of another bit
    depth or with several channels, and a header value that is not a number are refused
    with a :class:`~rsobench.errors.SpecError` (one line, exit 2 on the command line).
    Arrays are used as stored: row 0 is the first row of the file (for FITS the row of
    ``y = 1``, which FITS viewers draw at the bottom; for PNG and TIFF the top row), and
    rsobench's images and camera frame take row 0 as the top (camera +y runs down the
    rows, +x along them).

The photometric scale (:class:`Readout`)
    rsobench's images hold electrons over ``full_well_e``, bias removed, clipped to
    [0, 1] (:mod:`rsobench.sim.degrade`). A frame's counts ``c`` (ADU) map to it as
    ``clip((c - BIAS) * (GAIN / full_well_e), 0, 1)`` with ``full_well_e = (SATURATE -
    BIAS) * GAIN``, in float32 as the dataset's images: 1.0 is the saturation level.
    GAIN (e/ADU), RDNOISE (e), SATURATE (ADU) and EXPTIME (s) come from a FITS header when
    it has them and from the options otherwise; for PNG and TIFF, SATURATE defaults to the
    bit depth's full scale (255 or 65535). BIAS (ADU, default 0: the counts are already
    bias-subtracted) and the sky level (electrons, default: measured on the region of
    interest with :func:`~rsobench.sim.degrade.clipped_sky`) are options. EXPTIME is only
    recorded: the scale is per exposure, as the dataset's. A dataset frame written as
    ADU, ``round(image * full_well_e / gain)``, with its condition's gain, read noise,
    ``SATURATE = full_well_e / gain`` and sky reads back bit for bit, and
    :meth:`Readout.sensor` gives the :class:`~rsobench.sim.degrade.SensorModel` whose
    :func:`~rsobench.sim.degrade.estimate_noise_sigma` is the noise figure ``evaluate``
    gives that frame.

The region of interest (:func:`region_of_interest`)
    ``full``; ``x,y,w,h`` (the 0-based column and row of the top-left corner, width and
    height, in stored array order); or ``auto``: a window of a given size (a learned
    method's training frame size) centred on the brightest extended source, and the
    whole frame where the window covers it or no size is given. Detection: the frame
    smoothed by a Gaussian of :data:`SMOOTH_PX`, its connected regions (8-neighbours)
    standing :data:`DETECT_SIGMA` clipped standard deviations above the clipped median;
    a region is extended, not a star or a hot pixel, when the share of its flux in its
    brightest pixel is below :data:`EXTENDED_RATIO` times that of a point source (the PSF
    after the same smoothing); the window is centred on the flux centroid of the extended
    region with the most flux and shifted to stay inside the frame.

Outputs
    :func:`write_restoration` writes FITS (the restoration in the primary HDU, float32 on
    the photometric scale; the input region in extension ``INPUT``; the scale, the region,
    the source file's sha256 and the caller's cards in the header) and
    :func:`write_side_by_side` a PNG of the input and the restoration; both atomically
    (:mod:`rsobench.files`).
"""

from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SpecError
from .files import atomic_write, sha256_file
from .sim.degrade import SensorModel, clipped_sky

SMOOTH_PX = 1.0          # Gaussian sigma of the smoothing before detection, pixels
DETECT_SIGMA = 5.0       # detection threshold above the sky, in clipped standard deviations
EXTENDED_RATIO = 0.5     # extended: peak share of the flux below this x a point source's
KINDS = {b"SIMPLE  =": "fits", b"\x89PNG\r\n\x1a\n": "png", b"II*\x00": "tiff", b"MM\x00*": "tiff"}
BIT_DEPTHS = (8, 16)
STRING_CARD_MAX = 68     # characters of a string value that fit in one FITS card (80 - "KEYWORD = ''")
FRAME_ALLOWED = "a FITS file with a 2-D image, or a single-channel 8- or 16-bit PNG or TIFF"
# option name, header keyword (None: options only), what is allowed
FIELDS = {
    "gain": ("--gain", "GAIN", "electrons per ADU, above 0"),
    "read_noise": ("--read-noise", "RDNOISE", "electrons, at least 0"),
    "saturate": ("--saturate", "SATURATE", "ADU, above the bias level"),
    "exptime": ("--exptime", "EXPTIME", "seconds, above 0"),
    "bias": ("--bias", None, "ADU, a finite number"),
    "sky_e": ("--sky-e", None, "electrons per pixel, at least 0"),
}


@dataclass(frozen=True)
class ReadoutOptions:
    """What the command line says of the sensor; None where it says nothing.

    ``gain``, ``read_noise``, ``saturate`` and ``exptime`` are used where a FITS header
    lacks GAIN, RDNOISE, SATURATE and EXPTIME (and for PNG and TIFF); ``bias`` (ADU) and
    ``sky_e`` (electrons) for every frame.
    """

    gain: float | None = None
    read_noise: float | None = None
    saturate: float | None = None
    exptime: float | None = None
    bias: float | None = None
    sky_e: float | None = None


@dataclass(frozen=True)
class Readout:
    """How a frame's counts map to the photometric scale, and where each figure came from.

    Attributes
    ----------
    gain, read_noise, saturate, bias : float
        Electrons per ADU, read noise (electrons), saturation level and bias (ADU).
    exptime : float or None
        Seconds, recorded only.
    sky_e : float or None
        The sky level (electrons per pixel); None: measured on the region of interest.
    sources : dict
        Per field: ``"header"``, ``"option"``, ``"bit depth"`` or ``"default"``.
    """

    gain: float
    read_noise: float
    saturate: float
    bias: float
    exptime: float | None
    sky_e: float | None
    sources: dict

    @property
    def full_well_e(self) -> float:
        """The electrons that make 1.0: ``(saturate - bias) * gain``."""
        return (self.saturate - self.bias) * self.gain

    def photometric(self, counts: np.ndarray) -> np.ndarray:
        """(H, W) counts (ADU) -> float32 on the photometric scale, clipped to [0, 1]."""
        scaled = (np.asarray(counts, dtype=np.float64) - self.bias) * (self.gain / self.full_well_e)
        return np.clip(scaled, 0.0, 1.0).astype(np.float32)

    def sensor(self, image: np.ndarray) -> SensorModel:
        """The sensor model of the noise estimate, with the sky measured on ``image`` (the
        region of interest, photometric scale) unless ``sky_e`` was given."""
        sky_e = self.sky_e if self.sky_e is not None else float(clipped_sky(image)[0]) * self.full_well_e
        return SensorModel(sky_e=max(sky_e, 0.0), read_noise_e=self.read_noise, gain_e_per_adu=self.gain,
                           full_well_e=self.full_well_e)


@dataclass(frozen=True)
class Frame:
    """A checked frame: how its counts map to the photometric scale, and the image."""

    path: Path
    sha256: str
    kind: str                # "fits", "png" or "tiff"
    bit_depth: int           # PNG/TIFF: 8 or 16; FITS: BITPIX
    readout: Readout
    image: np.ndarray        # (H, W) float32, photometric scale


@dataclass(frozen=True)
class Roi:
    """A region of interest: top-left column ``x`` and row ``y``, ``width``, ``height``;
    ``mode`` ``"given"``, ``"full"`` or ``"auto"``; ``centre`` the detected object's (row,
    column) in the frame (auto only, None where nothing extended was found)."""

    x: int
    y: int
    width: int
    height: int
    mode: str
    centre: tuple[float, float] | None = None

    def crop(self, image: np.ndarray) -> np.ndarray:
        """The region of a (H, W) frame."""
        return image[self.y:self.y + self.height, self.x:self.x + self.width]

    def __str__(self) -> str:
        return f"{self.x},{self.y},{self.width},{self.height}"


def read_frame(path: str | Path, options: ReadoutOptions = ReadoutOptions()) -> Frame:
    """Read, check and scale one frame.

    Raises
    ------
    SpecError
        For a file that is missing or not an image rsobench reads, pixels that are not
        usable, or a sensor figure that is missing or not allowed (see the module
        docstring).
    """
    path = Path(path)
    if not path.is_file():
        raise SpecError("frame", str(path), f"an existing file: {FRAME_ALLOWED}")
    with open(path, "rb") as f:
        start = f.read(16)
    kind = next((k for magic, k in KINDS.items() if start.startswith(magic)), None)
    if kind is None:
        raise SpecError("frame", str(path), f"{FRAME_ALLOWED} (this file is none of them)")
    if kind == "fits":
        counts, header, bit_depth = _read_fits(path)
    else:
        counts, bit_depth = _read_png(path) if kind == "png" else _read_tiff(path)
        header = {}
    _check_pixels(counts, str(path))
    readout = _readout(path, kind, bit_depth, header, options)
    return Frame(path, sha256_file(path), kind, bit_depth, readout, readout.photometric(counts))


def _read_fits(path: Path) -> tuple[np.ndarray, object, int]:
    from .sim.kernel import read_fits_image

    counts, header = read_fits_image(path, "frame")
    return counts, header, int(header.get("BITPIX", 0))


def _read_png(path: Path) -> tuple[np.ndarray, int]:
    from PIL import Image, UnidentifiedImageError

    with open(path, "rb") as f:
        head = f.read(26)
    if len(head) < 26 or head[12:16] != b"IHDR":
        raise SpecError("frame", str(path), f"{FRAME_ALLOWED} (a PNG without its IHDR header)")
    bit_depth, colour = head[24], head[25]
    if colour != 0:
        names = {2: "RGB", 3: "palette", 4: "grey with alpha", 6: "RGBA"}
        raise SpecError("frame", f"{path}: {names.get(colour, f'colour type {colour}')} PNG",
                        "a single-channel (greyscale) image")
    if bit_depth not in BIT_DEPTHS:
        raise SpecError("frame", f"{path}: {bit_depth}-bit PNG", "an 8- or 16-bit PNG or TIFF")
    try:
        with Image.open(path) as image:
            counts = np.asarray(image)
    except (OSError, SyntaxError, ValueError, UnidentifiedImageError) as err:
        raise SpecError("frame", str(path), f"{FRAME_ALLOWED} ({_first_line(err)})") from None
    return counts.astype(np.float64), bit_depth


def _read_tiff(path: Path) -> tuple[np.ndarray, int]:
    import tifffile

    try:
        with tifffile.TiffFile(path) as tif:
            pages = len(tif.pages)
            page = tif.pages[0]
            bits, channels, dtype = page.bitspersample, page.samplesperpixel, page.dtype
            if pages == 1 and channels == 1 and bits in BIT_DEPTHS and dtype in (np.uint8, np.uint16):
                counts = page.asarray()
    except (OSError, ValueError, tifffile.TiffFileError) as err:
        raise SpecError("frame", str(path), f"{FRAME_ALLOWED} ({_first_line(err)})") from None
    if pages != 1:
        raise SpecError("frame", f"{path}: {pages} pages", "a TIFF holding one image")
    if channels != 1:
        raise SpecError("frame", f"{path}: {channels} samples per pixel", "a single-channel (greyscale) image")
    if bits not in BIT_DEPTHS or dtype not in (np.uint8, np.uint16):
        raise SpecError("frame", f"{path}: {bits}-bit {dtype} TIFF", "an 8- or 16-bit PNG or TIFF (unsigned integers)")
    return np.asarray(counts, dtype=np.float64), int(bits)


def _check_pixels(image: np.ndarray, where: str) -> None:
    """SpecError for an image without pixels, with non-finite ones, or all one value."""
    if image.ndim != 2 or image.size == 0:
        raise SpecError("frame", f"{where}: shape {image.shape}", "a 2-D image with pixels")
    bad = int(np.count_nonzero(~np.isfinite(image)))
    if bad:
        raise SpecError("frame", f"{where}: {bad} NaN/inf pixels", "finite pixel values (fill bad pixels first)")
    if image.min() == image.max():
        raise SpecError("frame", f"{where}: every pixel is {image.flat[0]:g}",
                        "an image whose pixels vary (not blank or all saturated)")


def _readout(path: Path, kind: str, bit_depth: int, header, options: ReadoutOptions) -> Readout:
    """The frame's sensor figures: header first (FITS), then the options, then defaults."""
    values, sources = {}, {}
    for name, (option, keyword, allowed) in FIELDS.items():
        given = getattr(options, name)
        found = _header_number(header, keyword, path, allowed) if keyword and kind == "fits" else None
        if found is not None:
            if given is not None and given != found:
                warnings.warn(f"{path.name}: header {keyword} = {found:g} used, {option} {given:g} ignored",
                              UserWarning, stacklevel=3)
            values[name], sources[name] = found, "header"
        elif given is not None:
            if not math.isfinite(given):
                raise SpecError(option, given, allowed)
            values[name], sources[name] = float(given), "option"
        else:
            values[name], sources[name] = None, "default"
    if values["bias"] is None:
        values["bias"] = 0.0
    if values["saturate"] is None and kind != "fits":
        values["saturate"], sources["saturate"] = float(2 ** bit_depth - 1), "bit depth"
    for name in ("gain", "read_noise", "saturate"):
        if values[name] is None:
            option, keyword, allowed = FIELDS[name]
            raise SpecError(f"{path.name}: {keyword}", None, f"{allowed}: in the FITS header, or {option}"
                            if kind == "fits" else f"{allowed}: pass {option} (a {kind.upper()} has no header)")
    checks = {"gain": values["gain"] > 0, "read_noise": values["read_noise"] >= 0,
              "saturate": values["saturate"] > values["bias"],
              "exptime": values["exptime"] is None or values["exptime"] > 0,
              "sky_e": values["sky_e"] is None or values["sky_e"] >= 0}
    for name, ok in checks.items():
        if not ok:
            option, keyword, allowed = FIELDS[name]
            label = keyword if sources[name] == "header" else option
            raise SpecError(f"{path.name}: {label}", values[name],
                            f"{allowed} (bias {values['bias']:g})" if name == "saturate" else allowed)
    return Readout(values["gain"], values["read_noise"], values["saturate"], values["bias"], values["exptime"],
                   values["sky_e"], sources)


def _header_number(header, keyword: str, path: Path, allowed: str) -> float | None:
    """A header keyword's value as a finite number, None if absent, else SpecError."""
    if keyword not in header:
        return None
    value = header[keyword]
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise SpecError(f"{path.name}: header {keyword}", value, f"a number: {allowed}")
    return float(value)


def _first_line(err: Exception) -> str:
    text = str(err).strip()
    return f"{type(err).__name__}: {text.splitlines()[0][:120]}" if text else type(err).__name__


def parse_size(text: str | None) -> tuple[int, int] | None:
    """``WxH`` (pixels) as (height, width); None for None."""
    if text is None:
        return None
    width, sep, height = str(text).lower().partition("x")
    if not (sep and width.isdigit() and height.isdigit() and int(width) > 0 and int(height) > 0):
        raise SpecError("--crop-size", text, "WIDTHxHEIGHT in pixels, e.g. 240x135")
    return int(height), int(width)


def region_of_interest(image: np.ndarray, roi: str, size: tuple[int, int] | None, psf: np.ndarray) -> Roi:
    """The region a method sees (see the module docstring).

    Parameters
    ----------
    image : (H, W) array
        The frame on the photometric scale.
    roi : str
        ``"auto"``, ``"full"`` or ``"x,y,w,h"``.
    size : (height, width), optional
        The window of ``auto`` (None: the whole frame).
    psf : (k, k) array
        The kernel: what a point source looks like, to tell it from an extended one.
    """
    h, w = image.shape
    if roi == "full":
        return Roi(0, 0, w, h, "full")
    if roi == "auto":
        if size is None or (size[0] >= h and size[1] >= w):
            return Roi(0, 0, w, h, "auto")
        centre = find_object(image, psf)
        if centre is None:
            warnings.warn(f"no extended source stands {DETECT_SIGMA:g} sigma above the sky: the window is "
                          "centred on the frame; pass --roi x,y,w,h to choose it", UserWarning, stacklevel=2)
        rows, cols = min(size[0], h), min(size[1], w)
        cy, cx = centre if centre is not None else ((h - 1) / 2, (w - 1) / 2)
        y0 = int(np.clip(round(cy - (rows - 1) / 2), 0, h - rows))
        x0 = int(np.clip(round(cx - (cols - 1) / 2), 0, w - cols))
        return Roi(x0, y0, cols, rows, "auto", centre)
    parts = str(roi).split(",")
    allowed = f"auto, full, or x,y,w,h in pixels inside the {w} x {h} frame (x, y: 0-based column and row of the " \
              "top-left corner)"
    if len(parts) != 4 or not all(p.strip().isdigit() for p in parts):
        raise SpecError("--roi", roi, allowed)
    x, y, width, height = (int(p) for p in parts)
    if width < 1 or height < 1 or x + width > w or y + height > h:
        raise SpecError("--roi", roi, allowed)
    region = Roi(x, y, width, height, "given")
    _check_pixels(region.crop(image), f"--roi {roi}")
    return region


def point_peak_share(psf: np.ndarray) -> float:
    """The share of a point source's flux in its brightest pixel after the detection smoothing."""
    from scipy.ndimage import gaussian_filter

    pad = int(math.ceil(4 * SMOOTH_PX))
    point = gaussian_filter(np.pad(np.asarray(psf, dtype=np.float64), pad), SMOOTH_PX, mode="constant")
    return float(point.max() / point.sum())


def find_object(image: np.ndarray, psf: np.ndarray) -> tuple[float, float] | None:
    """(row, column) flux centroid of the brightest extended source, or None (see the
    module docstring)."""
    from scipy import ndimage

    smoothed = ndimage.gaussian_filter(np.asarray(image, dtype=np.float64), SMOOTH_PX, mode="nearest")
    sky, noise = clipped_sky(smoothed)
    excess = smoothed - sky
    labels, count = ndimage.label(excess > DETECT_SIGMA * noise, structure=np.ones((3, 3), dtype=bool))
    if not count:
        return None
    index = np.arange(1, count + 1)
    flux = ndimage.sum_labels(excess, labels, index)
    peak = ndimage.maximum(excess, labels, index)
    extended = peak < EXTENDED_RATIO * point_peak_share(psf) * flux
    if not extended.any():
        return None
    best = index[extended][np.argmax(flux[extended])]
    row, col = ndimage.center_of_mass(excess, labels, best)
    return float(row), float(col)


def scale_cards(frame: Frame, sensor: SensorModel, roi: Roi, noise_sigma: float) -> dict:
    """FITS cards of a frame's source, scale, noise figure and region: {keyword: (value, comment)}."""
    r = frame.readout
    cards = {
        "SRCFILE": (frame.path.name, "source frame"),
        "SRCSHA": (frame.sha256, "sha256 of the source frame file"),
        "SRCKIND": (frame.kind, f"source format, {frame.bit_depth} bits (FITS: BITPIX)"),
        "GAIN": (r.gain, f"e/ADU ({r.sources['gain']})"),
        "RDNOISE": (r.read_noise, f"e ({r.sources['read_noise']})"),
        "SATURATE": (r.saturate, f"ADU ({r.sources['saturate']})"),
        "BIAS": (r.bias, f"ADU subtracted ({r.sources['bias']})"),
        "FULLWELL": (r.full_well_e, "e = 1.0: (SATURATE - BIAS) * GAIN"),
        "SKY_E": (sensor.sky_e, "sky e/pixel: " + ("given" if r.sky_e is not None else "measured on the ROI")),
        "NOISESIG": (noise_sigma, "noise sigma given to the method (photometric)"),
        "ROI_X": (roi.x, "region: 0-based column of its first pixel"),
        "ROI_Y": (roi.y, "region: 0-based row of its first pixel"),
        "ROI_W": (roi.width, "region width, pixels"),
        "ROI_H": (roi.height, "region height, pixels"),
        "ROIMODE": (roi.mode, "given, full or auto (window on the object)"),
    }
    if r.exptime is not None:
        cards["EXPTIME"] = (r.exptime, f"s ({r.sources['exptime']})")
    return cards


def write_restoration(path: str | Path, restored: np.ndarray, region: np.ndarray, cards: dict) -> Path:
    """Write a restoration as FITS atomically: the restoration (float32, primary HDU),
    the input region (extension ``INPUT``) and ``cards`` ({keyword: (value, comment)})."""
    from astropy.io import fits

    path = Path(path)
    primary = fits.PrimaryHDU(np.asarray(restored, dtype=np.float32))
    primary.header["BUNIT"] = ("photometric", "1.0 = FULLWELL electrons, bias removed")
    for keyword, (value, comment) in cards.items():
        if isinstance(value, str) and len(value) <= STRING_CARD_MAX and len(value) + len(comment) > STRING_CARD_MAX - 3:
            comment = ""        # no room beside a string of one card (sha256s); longer ones CONTINUE
        primary.header[keyword] = (value, comment)
    hdul = fits.HDUList([primary, fits.ImageHDU(np.asarray(region, dtype=np.float32), name="INPUT")])
    atomic_write(path, lambda tmp: hdul.writeto(tmp, output_verify="exception"))
    return path


def write_side_by_side(path: str | Path, before: np.ndarray, after: np.ndarray, titles: tuple[str, str]) -> Path:
    """A PNG of two photometric images side by side, square-root stretch, white at the
    first one's 99.9th percentile (stated in the figure)."""
    from .figures import new_figure, save_figure

    white = max(float(np.percentile(before, 99.9)), 1e-6)
    h, w = before.shape
    fig = new_figure(8.0, 4.0 * h / w + 0.6, layout="constrained")
    for ax, image, title in zip(fig.subplots(1, 2), (before, after), titles):
        ax.imshow(np.sqrt(np.clip(image, 0, None)), cmap="gray", vmin=0, vmax=math.sqrt(white),
                  interpolation="nearest")
        ax.set_title(title, fontsize=7)
        ax.set_axis_off()
    fig.suptitle(f"square-root stretch, white at {white:.3g} (the input's 99.9th percentile)", fontsize=7)
    return save_figure(fig, path, dpi=max(100, int(math.ceil(w / 3.8))))
