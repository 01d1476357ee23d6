"""The registry of benchmark methods.

A recovery method has ``restore(images, psf, noise_sigma) -> images``: ``images`` is
(N, H, W) or (H, W) float, ``psf`` the kernel (odd, sums to 1), ``noise_sigma`` the
per-pixel noise standard deviation (a number or one per image); it returns float images
of the same shape, and may set ``last_info`` (a dict of per-image arrays) for the
per-sample results.

>>> from rsobench.methods.registry import get_method
>>> method = get_method("gk-tikhonov", iterations=10)
>>> restored = method.restore(images, psf, noise_sigma)

Names: the built-ins (:data:`BUILTIN`), ``module:Class`` for a user's own class, and
classes that packages register under the entry-point group ``rsobench.methods``. Default
parameters of the built-ins are in ``baselines/<name>.toml`` (the paper's iteration
counts).
"""

from __future__ import annotations

import importlib
import tomllib
from importlib import metadata
from pathlib import Path

import numpy as np

from ..sim.blur import BlurOperator
from ..errors import SpecError

ENTRY_POINT_GROUP = "rsobench.methods"
BASELINES_DIR = Path(__file__).resolve().parents[2] / "baselines"


class NoRecovery:
    """Control: the degraded image as is."""

    name = "none"

    def __init__(self):
        self.params: dict = {}
        self.last_info: dict = {}

    def restore(self, images, psf, noise_sigma):
        return np.array(images, dtype=np.float64, copy=True)


class KrylovTikhonov:
    """A Krylov-Tikhonov deconvolution of :mod:`rsobench.methods.deconvolution`, discrepancy principle.

    The sky background is estimated as each frame's median (most of a frame is sky) and
    subtracted first: the clean target has a black sky, and the zero-boundary blur model
    cannot fit a constant pedestal at the frame edges.

    Parameters
    ----------
    iterations : int
        Krylov iterations, run exactly.
    eta : float
        Safety factor of the discrepancy principle, ``||A x - b|| = eta * delta``.
    fft_precision : {"float32", "float64"}
        Precision of the blur's FFTs (the Krylov recurrences are always float64).
        float32 is ~1.4x faster and changes results by ~2e-6 relative, far below the
        noise; float64 makes the adjoint exact to 1e-15.
    """

    name = ""
    solver_name = ""
    default_iterations = 10

    def __init__(self, iterations: int | None = None, eta: float = 1.01, fft_precision: str = "float32"):
        iterations = self.default_iterations if iterations is None else iterations
        if not isinstance(iterations, int) or isinstance(iterations, bool) or not 1 <= iterations <= 500:
            raise SpecError("iterations", iterations, "an integer from 1 to 500")
        if not isinstance(eta, (int, float)) or not 1.0 <= eta <= 10.0:
            raise SpecError("eta", eta, "a number from 1 to 10")
        if fft_precision not in ("float32", "float64"):
            raise SpecError("fft_precision", fft_precision, "'float32' or 'float64'")
        self.params = {"iterations": iterations, "eta": float(eta), "fft_precision": fft_precision}
        self.last_info: dict = {}

    def restore(self, images, psf, noise_sigma):
        from . import deconvolution

        solver = getattr(deconvolution, self.solver_name)
        images = np.asarray(images, dtype=np.float64)
        sky = np.median(images, axis=(-2, -1), keepdims=True)
        operator = BlurOperator(psf, images.shape[-2:], dtype=np.dtype(self.params["fft_precision"]).type)
        restored, info = solver(images - sky, psf, noise_sigma, iterations=self.params["iterations"],
                                eta=self.params["eta"], operator=operator)
        self.last_info = {
            "regularization": np.atleast_1d(info.regularization),
            "residual_norm": np.atleast_1d(info.residual_norm),
            "discrepancy_met": np.atleast_1d(info.discrepancy_met),
        }
        return restored


class GKTikhonov(KrylovTikhonov):
    """Golub-Kahan-Tikhonov (the paper's default: 10 iterations)."""

    name = "gk-tikhonov"
    solver_name = "gk_tikhonov"
    default_iterations = 10


class ArnoldiTikhonov(KrylovTikhonov):
    """Arnoldi-Tikhonov (the paper: 20 iterations)."""

    name = "arnoldi-tikhonov"
    solver_name = "arnoldi_tikhonov"
    default_iterations = 20


class HybridGMRES(KrylovTikhonov):
    """Hybrid GMRES (the paper: 20 iterations)."""

    name = "hgmres"
    solver_name = "hybrid_gmres"
    default_iterations = 20


BUILTIN = {cls.name: cls for cls in (NoRecovery, ArnoldiTikhonov, HybridGMRES, GKTikhonov)}


def baseline_params(name: str) -> dict:
    """Default parameters of a built-in method from ``baselines/<name>.toml`` (empty if none)."""
    path = BASELINES_DIR / f"{name}.toml"
    if not path.is_file():
        return {}
    return dict(tomllib.loads(path.read_text()).get("params", {}))


def available_methods() -> list[str]:
    """Names that :func:`get_method` accepts besides ``module:Class``."""
    names = set(BUILTIN)
    names |= {ep.name for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}
    return sorted(names)


def method_class(name: str):
    """The class behind a method name (built-in, entry point, or ``module:Class``)."""
    if name in BUILTIN:
        return BUILTIN[name]
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            return ep.load()
    if ":" in name:
        module_name, _, attr = name.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise SpecError("method", name, f"an importable module:Class ({exc})") from None
        if not hasattr(module, attr):
            raise SpecError("method", name, f"module {module_name} has no attribute {attr!r}")
        return getattr(module, attr)
    raise SpecError("method", name, f"one of {', '.join(available_methods())}, or module:Class")


def get_method(name: str, **params):
    """A method instance: the baseline's defaults from ``baselines/``, overridden by ``params``."""
    cls = method_class(name)
    merged = {**baseline_params(name), **params} if name in BUILTIN else params
    try:
        method = cls(**merged)
    except TypeError as exc:
        raise SpecError("--param", merged, f"parameters that {name} takes ({exc})") from None
    if not callable(getattr(method, "restore", None)):
        raise SpecError("method", name, "a class with restore(images, psf, noise_sigma)")
    return method
