"""The built-in recovery methods: no recovery, and the three Krylov-Tikhonov deconvolutions.

Default parameters (the paper's iteration counts) are in ``baselines/<name>.toml``; the
solvers are in :mod:`rsobench.methods.deconvolution`.
"""

from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_limits

from ..errors import SpecError, check_number
from ..sim.blur import BlurOperator


class NoRecovery:
    """Control: the degraded image as is (sky background and noise included)."""

    name = "none"
    task = "recovery"
    description = "No recovery (the degraded image)"

    def __init__(self):
        self.params: dict = {}

    def restore(self, images, psf, noise_sigma):
        return np.array(images, dtype=np.float64, copy=True)


class KrylovTikhonov:
    """A Krylov-Tikhonov deconvolution of :mod:`rsobench.methods.deconvolution`, with the
    regularization parameter by the discrepancy principle.

    The sky background is estimated as each frame's median (most of a frame is sky) and
    subtracted first: the clean target has a black sky, and the zero-boundary blur model
    cannot fit a constant pedestal at the frame edges. The solver's BLAS runs on one
    thread: a multi-threaded dot product sums in another order, and the results would
    depend (at 1e-14) on the process's thread count, which differs between a dask worker
    and the calling process. The FFTs dominate the time; measured no slower.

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
    task = "recovery"
    description = ""
    solver_name = ""
    default_iterations = 10

    def __init__(self, iterations: int | None = None, eta: float = 1.01, fft_precision: str = "float32"):
        iterations = check_number("iterations", self.default_iterations if iterations is None else iterations,
                                  1, 500, integer=True)
        eta = check_number("eta", eta, 1.0, 10.0)
        if fft_precision not in ("float32", "float64"):
            raise SpecError("fft_precision", fft_precision, "'float32' or 'float64'")
        self.params = {"iterations": iterations, "eta": eta, "fft_precision": fft_precision}

    def restore(self, images, psf, noise_sigma):
        """Deconvolve; returns ``(restored, info)`` with per-image ``regularization``,
        ``residual_norm``, ``discrepancy_met`` (and for hybrid GMRES the
        ``regularization_path`` and ``residual_path`` over the iterations)."""
        from . import deconvolution

        solver = getattr(deconvolution, self.solver_name)
        images = np.asarray(images, dtype=np.float64)
        sky = np.median(images, axis=(-2, -1), keepdims=True)
        operator = BlurOperator(psf, images.shape[-2:], dtype=np.dtype(self.params["fft_precision"]).type)
        with threadpool_limits(1, user_api="blas"):
            restored, info = solver(images - sky, psf, noise_sigma, iterations=self.params["iterations"],
                                    eta=self.params["eta"], operator=operator)
        per_image = {
            "regularization": np.atleast_1d(info.regularization),
            "residual_norm": np.atleast_1d(info.residual_norm),
            "discrepancy_met": np.atleast_1d(info.discrepancy_met),
        }
        if info.regularization_path is not None:
            per_image["regularization_path"] = np.atleast_2d(info.regularization_path)
            per_image["residual_path"] = np.atleast_2d(info.residual_path)
        return restored, per_image


class GKTikhonov(KrylovTikhonov):
    """Golub-Kahan-Tikhonov (the paper's default: 10 iterations)."""

    name = "gk-tikhonov"
    description = "Golub-Kahan-Tikhonov, discrepancy principle"
    solver_name = "gk_tikhonov"
    default_iterations = 10


class ArnoldiTikhonov(KrylovTikhonov):
    """Arnoldi-Tikhonov (the paper: 20 iterations)."""

    name = "arnoldi-tikhonov"
    description = "Arnoldi-Tikhonov, discrepancy principle"
    solver_name = "arnoldi_tikhonov"
    default_iterations = 20


class HybridGMRES(KrylovTikhonov):
    """Hybrid GMRES (the paper: 20 iterations), its regularization path kept per image."""

    name = "hgmres"
    description = "Hybrid GMRES, discrepancy principle"
    solver_name = "hybrid_gmres"
    default_iterations = 20
