"""Krylov-Tikhonov deconvolution baselines: Golub-Kahan-Tikhonov, Arnoldi-Tikhonov, hybrid GMRES.

A degraded image is modelled as ``b = A x + e``: ``A`` is the zero-boundary 'same'
convolution with the PSF kernel and ``e`` the noise, of norm ``delta = sigma * sqrt(H * W)``
for a per-pixel standard deviation ``sigma``. Each method projects the Tikhonov problem

    min_x ||A x - b||^2 + lambda^2 ||x||^2

onto a ``k``-dimensional Krylov subspace with an orthonormal basis ``V_k`` (``x = V_k y``),
where it becomes a small ``(k + 1) x k`` problem ``min ||M y - beta e1||^2 +
lambda^2 ||y||^2`` with ``A V_k = U_{k+1} M`` and ``b = beta U_{k+1} e1``. Because both
bases are orthonormal, ``||A x - b|| = ||M y - beta e1||`` and ``||x|| = ||y||``, so
``lambda`` is chosen on the small problem by the discrepancy principle,
``||A x - b|| = eta * delta``, solved per image through the SVD of ``M`` (the residual
grows monotonically with ``lambda``; a safeguarded Newton iteration in ``log lambda``).

- :func:`gk_tikhonov`: Golub-Kahan bidiagonalisation started with ``b`` (``V_k`` spans
  ``K_k(A^T A, A^T b)``, ``M`` lower bidiagonal), full reorthogonalisation of both bases,
  exactly ``iterations`` steps (Calvetti, Morigi, Reichel & Sgallari 2000).
- :func:`arnoldi_tikhonov`: the Arnoldi process with ``v1 = b / ||b||`` (``V_k`` spans
  ``K_k(A, b)``, ``M`` upper Hessenberg), modified Gram-Schmidt against every previous
  basis vector including the current one, then a second (classical) reorthogonalisation
  pass (Calvetti et al. 2000; Gazzola, Novati & Russo 2015).
- :func:`hybrid_gmres`: the same Arnoldi projection, regularised at every iteration
  ``j = 1..k`` with its own ``lambda_j`` from the discrepancy principle on ``H_j``
  (Chung, Nagy & O'Leary 2008; Gazzola, Novati & Russo 2015). It runs exactly
  ``iterations`` steps, so its final iterate is, by construction, the Arnoldi-Tikhonov
  solution with the same number of iterations, and its iterate at step ``j`` is the
  Arnoldi-Tikhonov solution with ``j`` iterations. What it adds is the path: ``lambda_j``
  and the residual at every step (``RestoreInfo.regularization_path`` and
  ``residual_path``), the record of semi-convergence that a stopping rule would act on.

Differences from TRIPS-Py (Pasha, Gazzola, Sanderford & Ugwu 2024), which the paper used:
its Golub-Kahan-Tikhonov ignores the iteration count (always 3 steps); its Arnoldi
process does not orthogonalise against the current basis vector, so the basis is not
orthonormal and Arnoldi-Tikhonov does worse than no deconvolution; and its discrepancy
principle silently falls back to no regularisation when it cannot be met. Here the bases
are orthonormal (tested), the requested number of steps is run (one forward and, for
Golub-Kahan, one adjoint blur per step and image), the adjoint is exact, and when the
discrepancy principle cannot be met within the Krylov subspace (even ``lambda = 0`` leaves
a residual above ``eta * delta``) the method warns once per call, records
``discrepancy_met = False`` per image and says in ``RestoreInfo.note`` what it used
instead: ``lambda = 0``, the projected least-squares solution (the plain LSQR or GMRES
iterate, which the small Krylov dimension itself regularises). When ``||b|| <= eta *
delta`` (an empty or noise-only image) ``x = 0`` meets the principle: it is returned with
``lambda = inf``.

Recurrences run in float64 over batches of ``batch_size`` images (each image its own
basis; inner products per image), so that every blur is one batched real FFT. The
operator's FFTs are float64 by default (the adjoint exact to ~1e-15); passing
``operator=BlurOperator(psf, shape, dtype=np.float32)`` runs them in single precision
while the recurrences stay float64: 1.3-1.6x faster for Golub-Kahan-Tikhonov, with
restorations and residuals within ~2e-6 (relative) of the float64 ones. Small batches
(2-8) are fastest on a CPU, because a batch's bases should stay in cache; see
``benchmarks/test_bench_deconvolution.py``. Results are not clipped to [0, 1].

A measured caveat: on these images (noise sigma ~1e-3, a PSF of 2-3 px FWHM)
Golub-Kahan-Tikhonov at the paper's 10 iterations cannot yet meet the discrepancy
principle (the 10-dimensional space does not fit the data to the noise level), so it
warns and returns the 10-step LSQR iterate; about 40 steps meet it. Arnoldi-Tikhonov
meets it at 10-20 steps.

References
----------
Calvetti, D., Morigi, S., Reichel, L. & Sgallari, F. (2000), Tikhonov regularization and
the L-curve for large discrete ill-posed problems, J. Comput. Appl. Math. 123, 423-446.
Chung, J., Nagy, J. G. & O'Leary, D. P. (2008), A weighted-GCV method for Lanczos-hybrid
regularization, Electron. Trans. Numer. Anal. 28, 149-167.
Gazzola, S., Novati, P. & Russo, M. R. (2015), On Krylov projection methods and Tikhonov
regularization, Electron. Trans. Numer. Anal. 44, 83-123.
Pasha, M., Gazzola, S., Sanderford, C. & Ugwu, U. O. (2024), TRIPs-Py: Techniques for
regularization of inverse problems in Python, Numer. Algorithms.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from ..sim.blur import BlurOperator
from ..sim.kernel import check_kernel
from ..errors import SpecError, check_number

# A new basis vector whose norm after orthogonalisation is below this share of the
# operator output it came from is rounding noise: the Krylov subspace is invariant
# ("lucky breakdown"), and the vector is set to zero instead of being normalised.
_BREAKDOWN = 1e-12
# Safeguarded Newton steps for the discrepancy equation, and its tolerance on log(r^2).
_NEWTON_STEPS = 100
_NEWTON_TOL = 1e-13


def check_images(images) -> np.ndarray:
    """Validate a batch of images.

    Parameters
    ----------
    images : array_like
        One ``(H, W)`` image or an ``(N, H, W)`` batch of finite floating-point values.

    Returns
    -------
    numpy.ndarray
        The images as an array of the same shape and dtype.

    Raises
    ------
    SpecError
        For field ``images`` when the array is not 2-D or 3-D, is empty in ``H`` or
        ``W``, is not of a real floating-point dtype, or holds NaN or infinity.
    """
    array = np.asarray(images)
    if array.ndim not in (2, 3) or 0 in array.shape[-2:]:
        raise SpecError("images", f"shape {array.shape}", "an (H, W) image or an (N, H, W) batch")
    if not np.issubdtype(array.dtype, np.floating):
        raise SpecError("images", f"dtype {array.dtype}", "a real floating-point array")
    bad = np.count_nonzero(~np.isfinite(array))
    if bad:
        raise SpecError("images", f"{bad} non-finite values", "finite values (no NaN or inf)")
    return array


class KrylovProjection(NamedTuple):
    """A Krylov projection of a batch: ``A V = U M`` and ``b = beta U[:, 0]`` per image.

    Attributes
    ----------
    U : numpy.ndarray
        ``(N, k + 1, H * W)`` orthonormal left basis (rows are basis vectors).
    V : numpy.ndarray
        ``(N, k, H * W)`` orthonormal right basis; for Arnoldi, the first ``k`` rows of
        ``U`` (a view).
    M : numpy.ndarray
        ``(N, k + 1, k)`` projected matrix: lower bidiagonal (Golub-Kahan) or upper
        Hessenberg (Arnoldi).
    beta : numpy.ndarray
        ``(N,)`` norms of the right-hand sides.

    After a breakdown (an invariant Krylov subspace, e.g. ``k`` equal to the number of
    pixels) the remaining basis vectors and entries of ``M`` are zero.
    """

    U: np.ndarray
    V: np.ndarray
    M: np.ndarray
    beta: np.ndarray


def _batch(b) -> np.ndarray:
    """``(N, H, W)`` (or ``(H, W)``) right-hand sides as ``(N, H * W)`` float64."""
    b = np.asarray(b, dtype=np.float64)
    b = b[None] if b.ndim == 2 else b
    return b.reshape(len(b), -1)


def _norm(x: np.ndarray) -> np.ndarray:
    """Per-row 2-norms of ``(N, P)``."""
    return np.sqrt(np.einsum("np,np->n", x, x))


def _normalise(w: np.ndarray, removed: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Write ``w / ||w||`` per row into ``out`` and return the norms.

    ``removed`` holds the squared norms of the components already taken out of ``w``
    (its recurrence and Gram-Schmidt coefficients), so that ``||w||^2 + removed`` is the
    squared norm of the operator output it came from. A row whose norm is at most
    ``_BREAKDOWN`` times that is a breakdown: it is written as zero, with norm 0.
    """
    norm = _norm(w)
    alive = norm > _BREAKDOWN * np.sqrt(norm ** 2 + removed)
    norm = np.where(alive, norm, 0.0)
    inverse = np.divide(1.0, norm, out=np.zeros_like(norm), where=alive)
    np.multiply(w, inverse[:, None], out=out)
    return norm


def _axpy(a: np.ndarray, x: np.ndarray, y: np.ndarray, scratch: np.ndarray) -> None:
    """``y[n] += a[n] * x[n]`` for every row, in place, through ``scratch``.

    Plain numpy rather than BLAS ``daxpy``: OpenBLAS threads level-1 calls of this size,
    and on a busy machine each call then waits milliseconds for a core (Arnoldi's
    modified Gram-Schmidt makes ~k^2 / 2 of them).
    """
    np.multiply(x, a[:, None], out=scratch)
    y += scratch


def _reorthogonalise(w: np.ndarray, basis: np.ndarray, scratch: np.ndarray) -> np.ndarray:
    """One classical Gram-Schmidt pass of ``w`` (N, P) against ``basis`` (N, m, P).

    Returns the coefficients ``basis @ w`` (N, m); ``w`` is updated in place, with
    ``scratch`` (of ``w``'s shape) as work space. Image by image, so that the second
    product finds the image's basis still in cache.
    """
    coefficients = np.empty(basis.shape[:2])
    for n in range(len(w)):
        np.matmul(basis[n], w[n], out=coefficients[n])
        w[n] -= np.matmul(coefficients[n], basis[n], out=scratch[n])
    return coefficients


def _orthogonalise(w, coefficient, previous, basis, scratch) -> np.ndarray:
    """Golub-Kahan's recurrence ``w -= coefficient * previous``, then one full
    reorthogonalisation pass against ``basis``; returns the squared norm taken out."""
    _axpy(-coefficient, previous, w, scratch)
    return coefficient ** 2 + (_reorthogonalise(w, basis, scratch) ** 2).sum(axis=1)


def _apply(op, x: np.ndarray, out: np.ndarray, adjoint: bool = False) -> None:
    """``A x`` (or ``A^T x``) for ``(N, H * W)`` rows, written into ``out`` (float64)."""
    images = x.reshape(len(x), *op.image_shape)
    np.copyto(out.reshape(images.shape), op.adjoint(images) if adjoint else op.forward(images))


def golub_kahan(op, b, k: int) -> KrylovProjection:
    """``k`` steps of Golub-Kahan bidiagonalisation with full reorthogonalisation.

    Starting from ``u1 = b / ||b||``, each step computes ``alpha_j v_j = A^T u_j -
    beta_j v_{j-1}`` and ``beta_{j+1} u_{j+1} = A v_j - alpha_j u_j``, and
    reorthogonalises the new vector against all previous vectors of its basis (one
    classical Gram-Schmidt pass on top of the recurrence, which is the first). Then
    ``A V_k = U_{k+1} B_k`` with the lower bidiagonal ``B_k`` (diagonal ``alpha``,
    subdiagonal ``beta``), and ``A^T U_k = V_k B_k[:k]^T``.

    Parameters
    ----------
    op : BlurOperator or DirectBlurOperator
        Any object with ``forward``, ``adjoint`` and ``image_shape``.
    b : numpy.ndarray
        ``(N, H, W)`` or ``(H, W)`` right-hand sides, one basis each.
    k : int
        Number of steps (the dimension of the right basis).

    Returns
    -------
    KrylovProjection
        ``U`` (N, k + 1, P), ``V`` (N, k, P), ``M = B_k`` (N, k + 1, k), ``beta``.
    """
    b = _batch(b)
    n, p = b.shape
    U = np.empty((n, k + 1, p))
    V = np.empty((n, k, p))
    B = np.zeros((n, k + 1, k))
    beta = _normalise(b, np.zeros(n), U[:, 0])
    w, scratch = np.empty((2, n, p))
    for j in range(k):
        _apply(op, U[:, j], w, adjoint=True)
        removed = (_orthogonalise(w, B[:, j, j - 1], V[:, j - 1], V[:, :j], scratch) if j
                   else np.zeros(n))
        B[:, j, j] = _normalise(w, removed, V[:, j])
        _apply(op, V[:, j], w)
        removed = _orthogonalise(w, B[:, j, j], U[:, j], U[:, :j + 1], scratch)
        B[:, j + 1, j] = _normalise(w, removed, U[:, j + 1])
    return KrylovProjection(U, V, B, beta)


def arnoldi(op, b, k: int) -> KrylovProjection:
    """``k`` steps of the Arnoldi process, modified Gram-Schmidt plus a second pass.

    Starting from ``v1 = b / ||b||``, each step orthogonalises ``w = A v_j`` by modified
    Gram-Schmidt against every basis vector ``v_1, ..., v_j`` (the current one
    included, which TRIPS-Py leaves out), then once more by a classical Gram-Schmidt pass
    whose coefficients are added to the Hessenberg column. Then ``A V_k = V_{k+1} H_k``.

    Parameters
    ----------
    op : BlurOperator or DirectBlurOperator
        Any object with ``forward`` and ``image_shape``; ``A`` must be square.
    b : numpy.ndarray
        ``(N, H, W)`` or ``(H, W)`` right-hand sides, one basis each.
    k : int
        Number of steps.

    Returns
    -------
    KrylovProjection
        ``U = V_{k+1}`` (N, k + 1, P), ``V = V_k`` (a view of its first ``k`` rows),
        ``M = H_k`` (N, k + 1, k), ``beta``.
    """
    b = _batch(b)
    n, p = b.shape
    Q = np.empty((n, k + 1, p))
    H = np.zeros((n, k + 1, k))
    beta = _normalise(b, np.zeros(n), Q[:, 0])
    w, scratch = np.empty((2, n, p))
    for j in range(k):
        _apply(op, Q[:, j], w)
        for i in range(j + 1):
            H[:, i, j] = np.einsum("np,np->n", Q[:, i], w)
            _axpy(-H[:, i, j], Q[:, i], w, scratch)
        H[:, :j + 1, j] += _reorthogonalise(w, Q[:, :j + 1], scratch)
        H[:, j + 1, j] = _normalise(w, (H[:, :j + 1, j] ** 2).sum(axis=1), Q[:, j + 1])
    return KrylovProjection(Q, Q[:, :k], H, beta)


def _projected_tikhonov(M: np.ndarray, beta: np.ndarray, target: np.ndarray):
    """Solve ``min ||M y - beta e1||^2 + lambda^2 ||y||^2`` with the discrepancy principle.

    Per image, ``lambda`` solves ``r(lambda) = target`` where ``r`` is the residual norm,
    computed from the SVD ``M = P diag(s) Q^T``: with ``g = beta P^T e1``,
    ``r(lambda)^2 = sum_i (lambda^2 / (s_i^2 + lambda^2))^2 g_i^2 + g_perp^2``, which
    rises monotonically from the least-squares residual (``lambda -> 0``) to ``beta``
    (``lambda -> inf``). Singular values below ``(k + 1) * eps * s_max`` count as zero.

    Parameters
    ----------
    M : numpy.ndarray
        ``(N, k + 1, k)`` projected matrices.
    beta : numpy.ndarray
        ``(N,)`` norms of the right-hand sides.
    target : numpy.ndarray
        ``(N,)`` residual norms wanted, ``eta * delta``.

    Returns
    -------
    y : numpy.ndarray
        ``(N, k)`` coefficients of the solution in the right basis.
    lam : numpy.ndarray
        ``(N,)`` regularisation: ``inf`` where ``beta <= target`` (``y = 0``), ``0``
        where the least-squares residual exceeds ``target`` (the principle cannot be met).
    residual : numpy.ndarray
        ``(N,)`` the residual norms ``||M y - beta e1||``.
    met : numpy.ndarray
        ``(N,)`` bool: whether ``residual <= target`` (to rounding).
    """
    k = M.shape[2]
    P, s, Qt = np.linalg.svd(M, full_matrices=True)
    g = beta[:, None] * P[:, 0, :]
    null = s <= (k + 1) * np.finfo(float).eps * s.max(axis=1, initial=0.0)[:, None]
    g2 = np.where(null, 0.0, g[:, :k] ** 2)
    perp2 = g[:, k] ** 2 + np.where(null, g[:, :k] ** 2, 0.0).sum(axis=1)
    s2 = s ** 2
    zero = beta <= target
    met = zero | (np.sqrt(perp2) < target)
    solve = met & ~zero

    lam = np.where(zero, np.inf, 0.0)
    if solve.any():
        lam[solve] = np.exp(_discrepancy_log_lambda(s[solve], s2[solve], g2[solve],
                                                    perp2[solve], target[solve]))
    lam2 = (lam ** 2)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        filtered = np.where(null | zero[:, None], 0.0, s / (s2 + lam2))
        weight = np.where(zero[:, None], 1.0, lam2 / (s2 + lam2))
    weight = np.where(null, 1.0, weight)
    residual = np.sqrt(((weight ** 2) * g2).sum(axis=1) + perp2)
    residual = np.where(zero, beta, residual)
    y = np.einsum("nji,nj->ni", Qt, filtered * g[:, :k])
    return y, lam, residual, met


def _discrepancy_log_lambda(s, s2, g2, perp2, target) -> np.ndarray:
    """``log lambda`` with ``r(lambda) = target``, by safeguarded Newton on ``log r^2``.

    Each image's root is bracketed in ``[log s_min - 20, log s_max + 20]`` (positive
    singular values), and a Newton step that leaves the bracket is replaced by bisection.
    """
    positive = np.where(s2 > 0, s, np.inf).min(axis=1)
    lo = np.log(positive) - 20.0
    hi = np.log(s.max(axis=1)) + 20.0
    t = 0.5 * (lo + hi)
    goal = 2.0 * np.log(target)
    for _ in range(_NEWTON_STEPS):
        lam2 = np.exp(2.0 * t)[:, None]
        weight = lam2 / (s2 + lam2)
        terms = weight ** 2 * g2
        phi = terms.sum(axis=1) + perp2
        f = np.log(phi) - goal
        if np.all(np.abs(f) < _NEWTON_TOL):
            break
        slope = (4.0 * terms * (1.0 - weight)).sum(axis=1) / phi
        hi = np.where(f > 0, t, hi)
        lo = np.where(f > 0, lo, t)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = t - f / slope
        inside = np.isfinite(step) & (step > lo) & (step < hi)
        t = np.where(inside, step, 0.5 * (lo + hi))
    return t


class DiscrepancyWarning(RuntimeWarning):
    """The discrepancy principle could not be met for some images (recorded per image)."""


@dataclass
class RestoreInfo:
    """What a restoration chose, per image.

    Attributes
    ----------
    regularization : numpy.ndarray
        ``lambda`` per image: ``0`` where the discrepancy principle could not be met,
        ``inf`` where ``x = 0`` meets it (``||b|| <= eta * delta``).
    residual_norm : numpy.ndarray
        ``||A x - b||`` per image (evaluated on the projected problem, equal to the full
        one to rounding because the bases are orthonormal).
    delta : numpy.ndarray
        The noise norm used, ``sigma * sqrt(H * W)``.
    discrepancy_met : numpy.ndarray
        bool per image: ``residual_norm <= eta * delta`` (equality unless ``x = 0``).
    iterations : int
        Krylov steps run (exactly as requested).
    note : str
        What was done, in words, including what was used where the principle was not met.
    eta : float
        The discrepancy principle's safety factor.
    regularization_path, residual_path : numpy.ndarray or None
        :func:`hybrid_gmres` only: ``(N, iterations)`` ``lambda_j`` and residual norms of
        the iterate at every step ``j`` (``lambda_j = 0`` where step ``j`` could not meet
        the principle).
    """

    regularization: np.ndarray
    residual_norm: np.ndarray
    delta: np.ndarray
    discrepancy_met: np.ndarray
    iterations: int
    note: str
    eta: float
    regularization_path: np.ndarray | None = None
    residual_path: np.ndarray | None = None

    def to_dict(self) -> dict:
        """A JSON-able dict: arrays as (nested) lists, ``lambda = inf`` as ``None``."""
        return {
            "regularization": _jsonable(self.regularization),
            "residual_norm": _jsonable(self.residual_norm),
            "delta": _jsonable(self.delta),
            "discrepancy_met": [bool(v) for v in self.discrepancy_met],
            "iterations": int(self.iterations),
            "note": self.note,
            "eta": float(self.eta),
            "regularization_path": _jsonable(self.regularization_path),
            "residual_path": _jsonable(self.residual_path),
        }


def _jsonable(values):
    """Floats as nested lists, with non-finite values as ``None``."""
    if values is None:
        return None

    def fix(value):
        if isinstance(value, list):
            return [fix(v) for v in value]
        return value if math.isfinite(value) else None

    return fix(np.asarray(values, dtype=float).tolist())


def _check_sigma(noise_sigma, n: int) -> np.ndarray:
    """Per-image noise standard deviations: a number or one per image, finite, >= 0."""
    try:
        sigma = np.asarray(noise_sigma, dtype=np.float64)
    except (TypeError, ValueError):
        raise SpecError("noise_sigma", noise_sigma, "a number or one number per image") from None
    if sigma.ndim == 0:
        sigma = np.full(n, float(sigma))
    elif sigma.shape != (n,):
        raise SpecError("noise_sigma", f"shape {sigma.shape}",
                        f"a number or one per image ({n} values)")
    if not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
        raise SpecError("noise_sigma", sigma.tolist() if n <= 8 else f"min {np.min(sigma)}",
                        "finite standard deviations >= 0")
    return sigma


def _operator_for(psf, image_shape: tuple[int, int], operator):
    """The operator to use: ``operator`` (checked against the images and psf) or a new
    :class:`BlurOperator`."""
    if operator is None:
        if psf is None:
            raise SpecError("psf", None, "a PSF kernel (or an operator)")
        return BlurOperator(psf, image_shape)
    if tuple(operator.image_shape) != image_shape:
        raise SpecError("images", f"shape {image_shape}",
                        f"images of the operator's shape {tuple(operator.image_shape)}")
    if psf is not None and not np.array_equal(check_kernel(psf), getattr(operator, "psf", psf)):
        raise SpecError("operator", type(operator).__name__, "an operator built for this psf")
    return operator


def _restore(images, psf, noise_sigma, iterations, eta, operator, batch_size, *,
             name: str, basis: Callable, iterate: str, path: bool = False):
    """Validate, then project and solve chunk by chunk; one warning for the whole call."""
    array = check_images(images)
    batch = array[None] if array.ndim == 2 else array
    n, h, w = batch.shape
    op = _operator_for(psf, (h, w), operator)
    sigma = _check_sigma(noise_sigma, n)
    k = check_number("iterations", iterations, 1, h * w, integer=True)
    eta = check_number("eta", eta, low=1.0)
    batch_size = check_number("batch_size", batch_size, low=1, integer=True)

    delta = sigma * math.sqrt(h * w)
    target = eta * delta
    x = np.empty((n, h * w))
    lam, residual = np.empty(n), np.empty(n)
    met = np.empty(n, dtype=bool)
    lam_path = np.empty((n, k)) if path else None
    residual_path = np.empty((n, k)) if path else None
    for start in range(0, n, batch_size):
        part = slice(start, start + batch_size)
        projection = basis(op, batch[part], k)
        for j in range(1, k + 1) if path else (k,):
            y, lam[part], residual[part], met[part] = _projected_tikhonov(
                projection.M[:, :j + 1, :j], projection.beta, target[part])
            if path:
                lam_path[part, j - 1], residual_path[part, j - 1] = lam[part], residual[part]
        x[part] = np.matmul(y[:, None, :], projection.V)[:, 0]

    zero, unmet = np.isinf(lam), ~met
    parts = [f"discrepancy principle ||A x - b|| = eta * delta met for "
             f"{n - unmet.sum()} of {n} images"]
    if zero.any():
        parts.append(f"{zero.sum()} with ||b|| <= eta * delta: x = 0 (lambda = inf)")
    if unmet.any():
        parts.append(
            f"not met for {unmet.sum()} of {n} images within the {k}-dimensional Krylov "
            f"subspace (even lambda -> 0 leaves a larger residual): used lambda = 0, the "
            f"projected least-squares solution (the plain {iterate} iterate); raise "
            f"iterations, or check noise_sigma")
        warnings.warn(f"{name}: discrepancy principle {parts[-1]}", DiscrepancyWarning,
                      stacklevel=3)
    info = RestoreInfo(regularization=lam, residual_norm=residual, delta=delta,
                       discrepancy_met=met, iterations=k, note="; ".join(parts), eta=eta,
                       regularization_path=lam_path, residual_path=residual_path)
    restored = x.reshape(batch.shape).astype(array.dtype, copy=False)
    return (restored[0] if array.ndim == 2 else restored), info


_PARAMETERS = """
    Parameters
    ----------
    images : numpy.ndarray
        ``(N, H, W)`` or ``(H, W)`` degraded images (finite floats).
    psf : numpy.ndarray or None
        The PSF kernel (see :func:`rsobench.sim.kernel.check_kernel`); may be None when
        ``operator`` is given.
    noise_sigma : float or array_like
        Per-pixel noise standard deviation, one number or one per image; the
        discrepancy principle uses the noise norm ``delta = sigma * sqrt(H * W)``.
    iterations : int, optional
        Krylov steps, run exactly.
    eta : float, optional
        Safety factor (>= 1): ``lambda`` makes ``||A x - b|| = eta * delta``.
    operator : BlurOperator or DirectBlurOperator, optional
        A prebuilt operator for these images (built from ``psf`` when None).
    batch_size : int, optional
        Images per batched recurrence (memory about ``batch_size * (iterations + 1) *
        H * W * 16`` bytes; 2-8 are fastest on a CPU).

    Returns
    -------
    restored : numpy.ndarray
        The restorations, of the images' shape and dtype (not clipped).
    info : RestoreInfo
        ``lambda``, residual, ``delta`` and whether the principle was met, per image.

    Warns
    -----
    RuntimeWarning
        Once per call, when the discrepancy principle cannot be met for some images.
"""


def _documented(method: Callable) -> Callable:
    """Append the parameters that the three methods share to ``method``'s docstring."""
    if method.__doc__:
        method.__doc__ += _PARAMETERS
    return method


@_documented
def gk_tikhonov(images, psf, noise_sigma, iterations=10, eta=1.01, operator=None,
                batch_size=4) -> tuple[np.ndarray, RestoreInfo]:
    """Golub-Kahan-Tikhonov: Tikhonov on ``K_k(A^T A, A^T b)`` by bidiagonalisation.

    Runs exactly ``iterations`` steps of :func:`golub_kahan` (one blur and one adjoint
    blur per step and image, full reorthogonalisation), then solves
    ``min ||B_k y - beta e1||^2 + lambda^2 ||y||^2`` with ``lambda`` from the discrepancy
    principle and returns ``x = V_k y`` (Calvetti, Morigi, Reichel & Sgallari 2000).
    TRIPS-Py's version always runs 3 steps whatever is asked.
    """
    return _restore(images, psf, noise_sigma, iterations, eta, operator, batch_size,
                    name="gk_tikhonov", basis=golub_kahan, iterate="LSQR")


@_documented
def arnoldi_tikhonov(images, psf, noise_sigma, iterations=20, eta=1.01, operator=None,
                     batch_size=4) -> tuple[np.ndarray, RestoreInfo]:
    """Arnoldi-Tikhonov: Tikhonov on ``K_k(A, b)`` by the Arnoldi process.

    Runs exactly ``iterations`` steps of :func:`arnoldi` (one blur per step and image;
    modified Gram-Schmidt against all previous vectors, the current one included, and a
    second pass), then solves ``min ||H_k y - beta e1||^2 + lambda^2 ||y||^2`` with
    ``lambda`` from the discrepancy principle and returns ``x = V_k y`` (Calvetti et al.
    2000; Gazzola, Novati & Russo 2015). Needs no adjoint; as ``A`` is not symmetric
    for a non-symmetric PSF, its subspace differs from Golub-Kahan's.
    """
    return _restore(images, psf, noise_sigma, iterations, eta, operator, batch_size,
                    name="arnoldi_tikhonov", basis=arnoldi, iterate="GMRES")


@_documented
def hybrid_gmres(images, psf, noise_sigma, iterations=20, eta=1.01, operator=None,
                 batch_size=4) -> tuple[np.ndarray, RestoreInfo]:
    """Hybrid GMRES: the Arnoldi projection, Tikhonov-regularised at every iteration.

    At each step ``j = 1..iterations`` of :func:`arnoldi`, the projected problem
    ``min ||H_j y - beta e1||^2 + lambda_j^2 ||y||^2`` is solved with its own
    ``lambda_j`` from the discrepancy principle (``lambda_j = 0``, a GMRES step, while
    ``H_j`` cannot meet it yet), as in the hybrid methods of Chung, Nagy & O'Leary (2008)
    and Gazzola, Novati & Russo (2015); it stops after exactly ``iterations`` steps.

    How it differs from :func:`arnoldi_tikhonov`, and where they agree: both project on
    the same Arnoldi basis (the basis after ``j`` steps is a prefix of the one after
    ``k``) with the same penalty and the same ``lambda`` rule, so the iterate at step
    ``j`` equals Arnoldi-Tikhonov with ``j`` iterations, and the returned (final) iterate
    equals Arnoldi-Tikhonov with ``iterations`` iterations. Arnoldi-Tikhonov regularises
    only the final projected problem; hybrid GMRES also returns the regularisation and
    residual at every step (``info.regularization_path``, ``info.residual_path``), at the
    cost of one small SVD per step. A stopping rule on that path, which the benchmark's
    fixed iteration counts leave out, is what would make their results differ.
    """
    return _restore(images, psf, noise_sigma, iterations, eta, operator, batch_size,
                    name="hybrid_gmres", basis=arnoldi, iterate="GMRES", path=True)
