"""The blur as a linear operator: zero-boundary convolution by FFT, with its exact adjoint.

One implementation serves both directions of the benchmark: the degradation stage blurs
renders with it (:mod:`rsobench.sim.degrade`) and the deconvolution baselines invert it
(:mod:`rsobench.methods.deconvolution`). ``A x`` is the 'same'-size zero-boundary convolution of
(N, H, W) images with a centred odd kernel, by real FFTs on a grid padded by the kernel
radius; ``A.T`` is its exact adjoint (correlation). :class:`DirectBlurOperator` does the
same by direct convolution (scipy), as TRIPS-Py blurred, for checks and benchmarks. Every
kernel passes :func:`rsobench.sim.kernel.check_kernel`.
"""

from __future__ import annotations

import math
import threading

import numpy as np
import scipy.fft

from ..errors import SpecError
from .kernel import check_kernel


class _Operator:
    """What the two blur operators share: shapes, counts, the adjoint view ``T``."""

    def __init__(self, psf, image_shape: tuple[int, int], dtype=np.float64):
        self.psf = check_kernel(psf, "psf")
        self.image_shape = tuple(int(n) for n in image_shape)
        if len(self.image_shape) != 2 or min(self.image_shape) < 1:
            raise SpecError("image_shape", image_shape, "(H, W) with H, W >= 1")
        if any(k > n for k, n in zip(self.psf.shape, self.image_shape)):
            raise SpecError("psf", f"shape {self.psf.shape}",
                            f"a kernel no larger than the images {self.image_shape}")
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise SpecError("dtype", str(self.dtype), "float32 or float64")
        self.radius = (self.psf.shape[0] // 2, self.psf.shape[1] // 2)
        self.n_forward = 0
        self.n_adjoint = 0

    @property
    def T(self) -> "_Adjoint":
        """The adjoint operator (its ``forward`` is this operator's ``adjoint``)."""
        return _Adjoint(self)

    def _images(self, x) -> tuple[np.ndarray, int]:
        """``x`` as an array of images, and how many images it holds."""
        x = np.asarray(x)
        if x.ndim < 2 or x.shape[-2:] != self.image_shape:
            raise SpecError("images", f"shape {x.shape}",
                            f"(..., {self.image_shape[0]}, {self.image_shape[1]}) images")
        return x, math.prod(x.shape[:-2])

    def forward(self, x) -> np.ndarray:
        """Blur: ``A x`` for ``(..., H, W)`` images."""
        x, count = self._images(x)
        self.n_forward += count
        return self._convolve(x)

    def adjoint(self, y) -> np.ndarray:
        """Correlate: ``A^T y`` for ``(..., H, W)`` images."""
        y, count = self._images(y)
        self.n_adjoint += count
        return self._correlate(y)


class _Adjoint:
    """``A.T``: an operator with ``forward`` and ``adjoint`` exchanged."""

    def __init__(self, op: _Operator):
        self.op = op
        self.image_shape = op.image_shape

    @property
    def T(self) -> _Operator:
        return self.op

    def forward(self, y) -> np.ndarray:
        return self.op.adjoint(y)

    def adjoint(self, x) -> np.ndarray:
        return self.op.forward(x)


class BlurOperator(_Operator):
    """Zero-boundary 'same' convolution with a centred odd kernel, by batched real FFTs.

    ``A x`` equals ``scipy.signal.convolve2d(x, psf, mode='same')`` per image, and
    ``A.T`` (:meth:`adjoint`) is its exact adjoint, the correlation. The FFT grid is the
    image padded by the kernel radius (enough for a zero boundary, since the kernel is
    stored with its centre at the origin) and rounded up to a fast real-FFT size. The
    row transforms skip the padding rows that are zero on input or discarded on output,
    and the padded work arrays are kept between calls (per thread, for the last batch
    shape), since allocating them afresh costs more than the FFTs themselves.

    Parameters
    ----------
    psf : array_like
        The kernel (it must pass :func:`rsobench.sim.kernel.check_kernel`), no larger
        than the images.
    image_shape : (int, int)
        ``(H, W)`` of the images.
    dtype : numpy dtype, optional
        float64 (default) or float32: the precision of the FFTs and of the output.

    Attributes
    ----------
    fft_shape : (int, int)
        The padded FFT grid.
    n_forward, n_adjoint : int
        How many images have been blurred and correlated (for benchmarking); reset them
        by assignment.
    """

    def __init__(self, psf: np.ndarray, image_shape: tuple[int, int], dtype=np.float64):
        super().__init__(psf, image_shape, dtype)
        self.fft_shape = tuple(scipy.fft.next_fast_len(n + r, real=True)
                               for n, r in zip(self.image_shape, self.radius))
        wrapped = np.zeros(self.fft_shape)
        wrapped[:self.psf.shape[0], :self.psf.shape[1]] = self.psf
        wrapped = np.roll(wrapped, (-self.radius[0], -self.radius[1]), axis=(0, 1))
        complex_dtype = np.result_type(self.dtype, np.complex64)
        self._spectrum = scipy.fft.rfft2(wrapped).astype(complex_dtype)
        self._spectrum_conj = np.conj(self._spectrum)
        self._local = threading.local()

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["_local"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._local = threading.local()

    def _buffers(self, lead: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        """This thread's zero-padded work arrays for a batch of shape ``lead``.

        Padding into fresh arrays on every call makes the allocator map and unmap
        megabytes each time, and the page faults cost more than the FFTs.
        """
        cached = getattr(self._local, "buffers", None)
        if cached is None or cached[0].shape[:-2] != lead:
            h, _ = self.image_shape
            rows, cols = self.fft_shape
            real = np.zeros((*lead, h, cols), self.dtype)
            spec = np.zeros((*lead, rows, cols // 2 + 1), self._spectrum.dtype)
            self._local.buffers = cached = real, spec
        return cached

    def _filter(self, x: np.ndarray, spectrum: np.ndarray) -> np.ndarray:
        h, w = self.image_shape
        cols = self.fft_shape[1]
        real, spec = self._buffers(x.shape[:-2])
        real[..., :w] = x
        spec[..., :h, :] = scipy.fft.rfft(real, axis=-1)
        spec[..., h:, :] = 0
        z = scipy.fft.fft(spec, axis=-2, overwrite_x=True)
        z *= spectrum
        z = scipy.fft.ifft(z, axis=-2, overwrite_x=True)
        return scipy.fft.irfft(z[..., :h, :], n=cols, axis=-1)[..., :w]

    def _convolve(self, x: np.ndarray) -> np.ndarray:
        return self._filter(x, self._spectrum)

    def _correlate(self, y: np.ndarray) -> np.ndarray:
        return self._filter(y, self._spectrum_conj)


class DirectBlurOperator(_Operator):
    """The same operator as :class:`BlurOperator`, by direct convolution per image.

    ``scipy.signal.convolve2d`` / ``correlate2d`` with ``mode='same'`` and a zero
    boundary, one image at a time, as TRIPS-Py blurs: slow, for the benchmark and as an
    independent check of the FFT operator. Same parameters and attributes.
    """

    def _map(self, x: np.ndarray, function) -> np.ndarray:
        flat = np.asarray(x, dtype=self.dtype).reshape(-1, *self.image_shape)
        kernel = self.psf.astype(self.dtype)
        out = np.empty_like(flat)
        for image, result in zip(flat, out):
            result[...] = function(image, kernel, mode="same")
        return out.reshape(x.shape)

    def _convolve(self, x: np.ndarray) -> np.ndarray:
        from scipy.signal import convolve2d    # here, not at import: scipy.signal takes ~0.5 s

        return self._map(x, convolve2d)

    def _correlate(self, y: np.ndarray) -> np.ndarray:
        from scipy.signal import correlate2d

        return self._map(y, correlate2d)
