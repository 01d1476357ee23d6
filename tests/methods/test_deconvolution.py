"""Deconvolution baselines: the blur operator, the Krylov bases, and the three methods.

The methods are checked against independent dense linear algebra on a small problem
(12 x 16 images, 5 x 5 PSF, the matrix built column by column), for the requested
iteration count, the discrepancy principle and its failure mode, and for beating no
recovery on a synthetic satellite at the benchmark's size.
"""

from __future__ import annotations

import json
import pickle
import warnings

import numpy as np
import pytest

from rsobench.methods.deconvolution import (
    arnoldi,
    arnoldi_tikhonov,
    check_images,
    gk_tikhonov,
    golub_kahan,
    hybrid_gmres,
)
from rsobench.errors import SpecError
from rsobench.sim.blur import BlurOperator, DirectBlurOperator
from rsobench.sim.kernel import check_kernel

METHODS = [gk_tikhonov, arnoldi_tikhonov, hybrid_gmres]
SMALL = (12, 16)


def gaussian(size: int, sigma: float) -> np.ndarray:
    r = size // 2
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    kernel = np.exp(-(xx ** 2 + yy ** 2) / (2 * sigma ** 2))
    return kernel / kernel.sum()


def skewed(shape: tuple[int, int], seed: int = 0) -> np.ndarray:
    """A non-symmetric, centred kernel: a random field on top of a central peak."""
    rng = np.random.default_rng(seed)
    kernel = 0.3 * rng.random(shape)
    kernel[shape[0] // 2, shape[1] // 2] += 2.0
    return kernel / kernel.sum()


def satellite(n: int, shape=(135, 240)) -> np.ndarray:
    """A bright body with a long truss and solar bars on black, slightly varied per image."""
    h, w = shape
    truth = np.zeros((n, h, w))
    for i in range(n):
        cy, cx = h // 2 + i, w // 2 - 2 * i
        truth[i, cy - 12:cy + 12, cx - 20:cx + 20] = 0.8
        truth[i, cy - 3:cy + 3, cx - 90:cx + 90] = 0.5
        truth[i, cy - 30:cy + 30, cx - 70:cx - 60] = 0.35
        truth[i, cy - 30:cy + 30, cx + 60:cx + 70] = 0.35
    return truth


def dense_matrix(op) -> np.ndarray:
    """The operator as a dense matrix, column j = A e_j."""
    h, w = op.image_shape
    p = h * w
    return op.forward(np.eye(p).reshape(p, h, w)).reshape(p, p).T


@pytest.fixture(scope="module")
def small():
    """A small problem: non-symmetric 5 x 5 PSF, dense A, three noisy images."""
    rng = np.random.default_rng(1)
    psf = gaussian(5, 1.0) + 0.02 * skewed((5, 5))
    psf /= psf.sum()
    op = BlurOperator(psf, SMALL)
    truth = np.zeros((3, *SMALL))
    truth[:, 3:8, 4:12] = 0.8
    truth[1, 6, 2:14] = 0.5
    truth[2] = rng.random(SMALL)
    sigma = 1e-2
    b = op.forward(truth) + sigma * rng.standard_normal(truth.shape)
    return psf, op, dense_matrix(op), b, sigma


@pytest.fixture(scope="module")
def iss():
    """The satellite at the benchmark's size, 25 x 25 Gaussian PSF, noise sigma 1e-3."""
    rng = np.random.default_rng(2)
    psf = gaussian(25, 2.0)
    truth = satellite(2)
    sigma = 1e-3
    blurred = BlurOperator(psf, truth.shape[1:]).forward(truth)
    return psf, truth, blurred + sigma * rng.standard_normal(truth.shape), sigma


# --- the operator --------------------------------------------------------------------


@pytest.mark.parametrize("psf", [np.ones((1, 1)), gaussian(3, 0.8), skewed((5, 5)),
                                 skewed((7, 3), seed=1), skewed((25, 25), seed=2)],
                         ids=["1x1", "3x3", "5x5-skewed", "7x3-skewed", "25x25-skewed"])
def test_adjoint_is_exact_and_matches_direct_convolution(psf):
    rng = np.random.default_rng(0)
    shape = (40, 50)
    op, direct = BlurOperator(psf, shape), DirectBlurOperator(psf, shape)
    x, y = rng.standard_normal((2, 3, *shape))
    ax, aty = op.forward(x), op.adjoint(y)
    lhs, rhs = np.vdot(ax, y), np.vdot(x, aty)
    assert abs(lhs - rhs) <= 1e-12 * abs(lhs)
    assert np.abs(ax - direct.forward(x)).max() <= 1e-10
    assert np.abs(aty - direct.adjoint(y)).max() <= 1e-10
    assert np.allclose(op.T.forward(y), aty) and op.T.T is op
    assert op.n_forward == 3 and op.n_adjoint == 6
    assert all(n >= s + k // 2 for n, s, k in zip(op.fft_shape, shape, psf.shape))


def test_operator_takes_single_images_float32_and_pickles():
    psf = skewed((5, 5))
    image = np.random.default_rng(0).random(SMALL)
    op = BlurOperator(psf, SMALL)
    exact = op.forward(image)
    single = BlurOperator(psf, SMALL, dtype=np.float32).forward(image)
    assert exact.shape == SMALL and single.dtype == np.float32
    assert np.abs(single - exact).max() < 1e-6
    assert np.array_equal(pickle.loads(pickle.dumps(op)).forward(image), exact)
    with pytest.raises(SpecError) as error:
        op.forward(np.zeros((3, 12, 15)))
    assert error.value.field == "images"


# --- the Krylov bases ----------------------------------------------------------------


@pytest.mark.parametrize("build", [arnoldi, golub_kahan])
def test_bases_are_orthonormal_and_the_relations_hold(build):
    rng = np.random.default_rng(3)
    shape, k = (30, 40), 25
    op = BlurOperator(skewed((7, 7)), shape)
    b = op.forward(rng.random((3, *shape))) + 1e-3 * rng.standard_normal((3, *shape))
    U, V, M, beta = build(op, b, k)
    assert U.shape == (3, k + 1, 30 * 40) and V.shape == (3, k, 30 * 40)
    assert M.shape == (3, k + 1, k)
    eye = np.eye(k + 1)
    assert np.abs(U @ U.transpose(0, 2, 1) - eye).max() < 1e-10
    assert np.abs(V @ V.transpose(0, 2, 1) - eye[:k, :k]).max() < 1e-10
    assert np.allclose(beta[:, None] * U[:, 0], b.reshape(3, -1), rtol=0, atol=1e-12)
    av = op.forward(V.reshape(3, k, *shape)).reshape(V.shape)
    assert np.abs(av - M.transpose(0, 2, 1) @ U).max() < 1e-10  # A V_k = U_{k+1} M
    below = np.tril(np.ones((k + 1, k), dtype=bool), -2)
    assert np.all(M[:, below] == 0)
    if build is golub_kahan:
        assert np.all(M[:, np.triu(np.ones((k + 1, k), dtype=bool), 1)] == 0)
        atu = op.adjoint(U[:, :k].reshape(3, k, *shape)).reshape(V.shape)
        assert np.abs(atu - M[:, :k] @ V).max() < 1e-10  # A^T U_k = V_k B_k^T
    else:
        assert np.shares_memory(U, V)


@pytest.mark.parametrize("method", METHODS)
def test_runs_exactly_the_requested_iterations(method, small):
    psf, _, _, b, sigma = small
    results = {}
    for k in (3, 10):
        op = BlurOperator(psf, SMALL)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            results[k], info = method(b, None, sigma, iterations=k, operator=op)
        assert info.iterations == k
        assert op.n_forward == len(b) * k
        assert op.n_adjoint == (len(b) * k if method is gk_tikhonov else 0)
    assert np.abs(results[3] - results[10]).max() > 1e-3


# --- against dense linear algebra ----------------------------------------------------


def restricted_tikhonov(A, b, basis, lam):
    """argmin over x in span(basis) of ||A x - b||^2 + lam^2 ||x||^2, densely."""
    q, _ = np.linalg.qr(basis)
    aq = A @ q
    z = np.linalg.solve(aq.T @ aq + lam ** 2 * np.eye(q.shape[1]), aq.T @ b)
    return q @ z


def krylov_matrix(A, start, k):
    columns = [start / np.linalg.norm(start)]
    for _ in range(k - 1):
        nxt = A @ columns[-1]
        columns.append(nxt / np.linalg.norm(nxt))
    return np.stack(columns, axis=1)


@pytest.mark.parametrize("method", METHODS)
def test_matches_dense_tikhonov_on_the_krylov_subspace(method, small):
    psf, _, A, b, sigma = small
    k = 6
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        x, info = method(b, psf, sigma, iterations=k)
    assert info.discrepancy_met.any()  # both branches (lambda > 0 and lambda = 0) seen
    for image, restored, lam in zip(b.reshape(len(b), -1), x.reshape(len(b), -1),
                                    info.regularization):
        if method is gk_tikhonov:
            space = krylov_matrix(A.T @ A, A.T @ image, k)  # K_k(A^T A, A^T b)
        else:
            space = krylov_matrix(A, image, k)  # K_k(A, b)
        expected = restricted_tikhonov(A, image, space, lam)
        assert np.abs(restored - expected).max() <= 1e-8 * np.abs(expected).max()


@pytest.mark.parametrize("method", [gk_tikhonov, arnoldi_tikhonov])
def test_full_space_equals_dense_tikhonov(method, small):
    psf, _, A, b, sigma = small
    n = A.shape[0]
    x, info = method(b, psf, sigma, iterations=n)
    assert info.discrepancy_met.all()
    for image, restored, lam in zip(b.reshape(len(b), -1), x.reshape(len(b), -1),
                                    info.regularization):
        expected = np.linalg.solve(A.T @ A + lam ** 2 * np.eye(n), A.T @ image)
        assert np.abs(restored - expected).max() <= 1e-9 * np.abs(expected).max()
        assert np.linalg.norm(A @ expected - image) == pytest.approx(1.01 * sigma * n ** 0.5,
                                                                     rel=1e-6)


# --- the discrepancy principle -------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
def test_discrepancy_principle_meets_eta_delta(method, iss):
    psf, _, b, sigma = iss
    op = BlurOperator(psf, b.shape[1:])
    sigmas = np.array([sigma, 2 * sigma])
    x, info = method(b, None, sigmas, iterations=40, eta=1.05, operator=op)
    delta = sigmas * np.sqrt(b[0].size)
    assert np.allclose(info.delta, delta) and info.discrepancy_met.all()
    assert np.all(info.regularization > 0) and np.all(np.isfinite(info.regularization))
    true_residual = np.linalg.norm((op.forward(x) - b).reshape(2, -1), axis=1)
    assert np.allclose(true_residual, 1.05 * delta, rtol=1e-6, atol=0)
    assert np.allclose(info.residual_norm, true_residual, rtol=1e-9, atol=0)
    assert info.regularization[1] > info.regularization[0]  # more noise, more smoothing
    assert "met for 2 of 2" in info.note


@pytest.mark.parametrize("method", METHODS)
def test_unmet_discrepancy_warns_once_and_is_recorded(method, small):
    psf, _, _, b, _ = small
    with pytest.warns(RuntimeWarning, match="not met for 3 of 3 images") as caught:
        x, info = method(b, psf, 1e-9, iterations=3, batch_size=1)
    assert len(caught) == 1 and method.__name__ in str(caught[0].message)
    assert not info.discrepancy_met.any() and np.all(info.regularization == 0)
    assert "lambda = 0" in info.note and "least-squares" in info.note
    assert np.all(info.residual_norm > 1.01 * info.delta)
    json.dumps(info.to_dict(), allow_nan=False)


@pytest.mark.parametrize("method", METHODS)
def test_empty_image_gives_zeros(method, small):
    psf, _, _, b, sigma = small
    images = np.stack([np.zeros(SMALL), b[0]]).astype(np.float32)
    x, info = method(images, psf, sigma)
    assert x.dtype == np.float32 and x.shape == images.shape
    assert np.all(x[0] == 0) and np.isinf(info.regularization[0])
    assert info.discrepancy_met[0] and info.residual_norm[0] == 0
    assert np.abs(x[1]).max() > 0.1
    record = info.to_dict()
    assert record["regularization"][0] is None
    json.dumps(record, allow_nan=False)
    single, _ = method(b[0], psf, sigma)
    assert single.shape == SMALL


def test_hybrid_gmres_agrees_with_arnoldi_tikhonov(small):
    """At every step j, hybrid GMRES's lambda_j and residual are Arnoldi-Tikhonov's with
    j iterations; at the last step the iterates coincide."""
    psf, _, _, b, sigma = small
    k = 10
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        hybrid, info = hybrid_gmres(b, psf, sigma, iterations=k)
        assert info.regularization_path.shape == (len(b), k)
        for j in (1, 4, 7, k):
            x, at = arnoldi_tikhonov(b, psf, sigma, iterations=j)
            assert np.allclose(info.regularization_path[:, j - 1], at.regularization,
                               rtol=1e-10, atol=0)
            assert np.allclose(info.residual_path[:, j - 1], at.residual_norm, rtol=1e-10)
    assert np.abs(hybrid - x).max() <= 1e-12 * np.abs(x).max()
    assert np.array_equal(info.regularization, at.regularization)
    assert np.array_equal(info.discrepancy_met, at.discrepancy_met)
    assert np.all(np.diff(info.residual_path, axis=1) <= 1e-12)  # non-increasing in j
    assert at.regularization_path is None


@pytest.mark.parametrize("method", METHODS)
def test_beats_no_recovery_on_a_satellite(method, iss):
    psf, truth, b, sigma = iss
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # GK at 10 steps: lambda = 0
        x, _ = method(b, psf, sigma)
    blurred_mse = ((b - truth) ** 2).mean(axis=(1, 2))
    restored_mse = ((x - truth) ** 2).mean(axis=(1, 2))
    assert np.all(restored_mse < 0.75 * blurred_mse)


# --- bad input -----------------------------------------------------------------------


def test_check_kernel_and_images_accept_good_input():
    psf = gaussian(5, 1.0)
    assert check_kernel(psf).dtype == np.float64
    assert check_kernel(np.full((3, 5), 1 / 15)).shape == (3, 5)  # flat: peak anywhere
    assert check_images(np.zeros((2, 4, 4), np.float32)).dtype == np.float32


@pytest.mark.parametrize("psf, why", [
    (np.full((4, 5), 1 / 20), "odd"),
    (np.ones((5, 5)), "sums to 1"),
    (np.pad(np.ones((1, 1)), ((0, 4), (0, 4))), "centred"),
    (np.pad(gaussian(3, 0.8), ((0, 4), (0, 4))), "centred"),
    (np.ones((1, 1, 1)), "2-D"),
    (np.array([[0.5, -0.1, 0.6]]), "non-negative"),
    (np.array([[np.nan]]), "finite"),
    (gaussian(17, 3.0), "no larger than the images"),
])
def test_bad_psf(psf, why, small):
    _, _, _, b, sigma = small
    with pytest.raises(SpecError, match=why) as error:
        gk_tikhonov(b, psf, sigma)
    assert error.value.field == "psf"


@pytest.mark.parametrize("images", [
    np.full((2, *SMALL), np.nan),
    np.full(SMALL, np.inf),
    np.zeros((2, 2, *SMALL)),
    np.zeros(5),
    np.zeros((2, *SMALL), dtype=int),
])
def test_bad_images(images):
    with pytest.raises(SpecError) as error:
        arnoldi_tikhonov(images, gaussian(5, 1.0), 1e-2)
    assert error.value.field == "images"


@pytest.mark.parametrize("sigma", [[1e-2, 1e-2], -1e-3, np.nan, [[1e-2] * 3], "x"])
def test_bad_noise_sigma(sigma, small):
    psf, _, _, b, _ = small
    with pytest.raises(SpecError) as error:
        hybrid_gmres(b, psf, sigma)
    assert error.value.field == "noise_sigma"


@pytest.mark.parametrize("field, kwargs", [
    ("iterations", {"iterations": 0}),
    ("iterations", {"iterations": 2.5}),
    ("iterations", {"iterations": 10_000}),
    ("eta", {"eta": 0.5}),
    ("batch_size", {"batch_size": 0}),
    ("images", {"operator": BlurOperator(gaussian(5, 1.0), (10, 10))}),
    ("operator", {"operator": BlurOperator(gaussian(3, 1.0), SMALL)}),
])
def test_bad_parameters(field, kwargs, small):
    psf, _, _, b, sigma = small
    with pytest.raises(SpecError) as error:
        gk_tikhonov(b, psf, sigma, **kwargs)
    assert error.value.field == field
