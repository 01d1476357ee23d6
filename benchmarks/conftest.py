"""Shared fixtures and helpers of the pytest-benchmark suite (``pytest benchmarks``, ``make bench``).

Inputs are synthetic and at the dataset's size, so no generated dataset is needed: clean
frames (135 x 240 float32, a body, a truss and four solar bars on a black sky, peaks 0.35-0.8
as the renders' photometric scale), a 25 x 25 Gaussian ePSF of 2.6 px FWHM (the shipped
condition's kernel size and width), and the degraded frames that
:func:`rsobench.sim.degrade.degrade_batch` makes of them with the default sensor model (halo,
bloom, sky, shot and read noise), with the noise figure an observer estimates from them.

Threads are explicit. The numpy/scipy benchmarks (blur, degradation, recovery) run on one
core: the ``one_core`` fixture limits BLAS to one thread (threadpoolctl) and scipy's FFTs to
one worker. The torch benchmarks get ``--bench-torch-threads`` (default: every core this
process may use) and run on ``--bench-device`` (default ``auto``: the GPU when there is one),
with oneDNN and torch's deterministic algorithms set per case. Each benchmark records these
settings, the images it processes per call and the load average in ``extra_info``;
``images_per_s`` there is the images per call over the median seconds per call.

Paired figures (:data:`RATIOS`): both sides are ordinary benchmarks of the same session; when
the second has run, the ratio of their images/s goes into the numerator's ``extra_info``
(``ratios``) and into the summary printed at the end of the run.
"""

from __future__ import annotations

import contextlib
import os

import numpy as np
import pytest
import scipy.fft

FRAME = (135, 240)
PSF_PX, PSF_FWHM_PX = 25, 2.6
DEGRADE_IMAGES = 32          # the largest batch a benchmark takes (pose inference)

# name -> (numerator, denominator): benchmark names whose images/s are compared
RATIOS = {
    "blur: FFT float64 / direct": ("test_blur[fft-float64]", "test_blur[direct-float64]"),
    "blur: FFT float32 / float64": ("test_blur[fft-float32]", "test_blur[fft-float64]"),
    "gk-tikhonov: FFT float64 / direct": ("test_gk_tikhonov_operator[fft-float64]",
                                          "test_gk_tikhonov_operator[direct-float64]"),
    "gk-tikhonov: FFT float32 / float64": ("test_gk_tikhonov_operator[fft-float32]",
                                           "test_gk_tikhonov_operator[fft-float64]"),
    "unet-cpu training: oneDNN / deterministic": ("test_unet_train[cpu-onednn]", "test_unet_train[cpu-deterministic]"),
    "unet-paper training: oneDNN / deterministic": ("test_unet_train[paper-onednn]",
                                                    "test_unet_train[paper-deterministic]"),
    "resnet18 crop 96 training: oneDNN / deterministic": ("test_pose_train[resnet18-crop96-onednn]",
                                                          "test_pose_train[resnet18-crop96-deterministic]"),
    "resnet18 full frame training: oneDNN / deterministic": ("test_pose_train[resnet18-frame-onednn]",
                                                             "test_pose_train[resnet18-frame-deterministic]"),
    "resnet50 crop 96 training: oneDNN / deterministic": ("test_pose_train[resnet50-crop96-onednn]",
                                                          "test_pose_train[resnet50-crop96-deterministic]"),
    "resnet50 full frame training: oneDNN / deterministic": ("test_pose_train[resnet50-frame-onednn]",
                                                             "test_pose_train[resnet50-frame-deterministic]"),
}
_rates: dict[str, tuple[float, dict]] = {}       # benchmark name -> (images/s, its extra_info)
_ratios: dict[str, tuple[float, float, float]] = {}   # RATIOS name -> (ratio, numerator, denominator images/s)


def usable_cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def pytest_addoption(parser):
    group = parser.getgroup("rsobench benchmarks")
    group.addoption("--bench-torch-threads", type=int, default=None,
                    help="torch intra-op threads (default: every usable core)")
    group.addoption("--bench-device", default="auto", help="auto (a GPU when there is one), cpu or cuda")


def pytest_benchmark_update_machine_info(config, machine_info):
    machine_info["usable_cores"] = usable_cores()       # the load average is per benchmark, in extra_info


@pytest.fixture
def record_images(benchmark):
    """``record_images(images, **info)``: put ``images`` per call, ``images_per_s`` (over the
    median seconds per call), the load average and ``info`` in the benchmark's
    ``extra_info``, and the ratios of :data:`RATIOS` whose two sides have now run."""
    def record(images: int, **info) -> None:
        extra = benchmark.extra_info
        extra.update(info, images_per_call=images, load_average=os.getloadavg()[0])
        if not benchmark.stats:             # --benchmark-disable: run once, nothing timed
            return
        rate = images / benchmark.stats.stats.median
        extra["images_per_s"] = rate
        _rates[benchmark.name] = rate, extra
        for label, (numerator, denominator) in RATIOS.items():
            if benchmark.name in (numerator, denominator) and numerator in _rates and denominator in _rates:
                (top, top_extra), (bottom, _) = _rates[numerator], _rates[denominator]
                top_extra.setdefault("ratios", {})[label] = top / bottom
                _ratios[label] = top / bottom, top, bottom

    return record


@pytest.hookimpl(trylast=True)        # after pytest-benchmark's tables
def pytest_terminal_summary(terminalreporter):
    if not _ratios:
        return
    terminalreporter.section("paired figures (images/s, medians of this run)")
    for label, (ratio, top, bottom) in _ratios.items():
        terminalreporter.write_line(f"{label}: {ratio:.2f}x ({top:.1f} / {bottom:.1f} images/s)")


@pytest.fixture
def slow_rounds(request) -> int:
    """Rounds of a slow benchmark run in pedantic mode (after one warm-up round):
    ``--benchmark-min-rounds``, so that a quick run can lower it for every case."""
    return int(request.config.getoption("benchmark_min_rounds"))


@pytest.fixture
def one_core(benchmark):
    """One BLAS thread and one FFT worker, for the per-core figures of numpy/scipy code."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1, user_api="blas"), scipy.fft.set_workers(1):
        benchmark.extra_info.update(blas_threads=1, scipy_fft_workers=1)
        yield


def gaussian_psf(size: int = PSF_PX, fwhm: float = PSF_FWHM_PX) -> np.ndarray:
    r = size // 2
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    kernel = np.exp(-(xx ** 2 + yy ** 2) / (2 * (fwhm / 2.3548) ** 2))
    return kernel / kernel.sum()


def satellites(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 135, 240) float32 clean frames: body, truss and four solar bars, placed at random."""
    h, w = FRAME
    truth = np.zeros((n, h, w), dtype=np.float32)
    for i in range(n):
        cy, cx = h // 2 + rng.integers(-10, 11), w // 2 + rng.integers(-20, 21)
        truth[i, cy - 12:cy + 12, cx - 20:cx + 20] = 0.8
        truth[i, cy - 3:cy + 3, cx - 90:cx + 90] = 0.5
        for side in (-1, 1):
            truth[i, cy - 30:cy + 30, cx + side * 65 - 5:cx + side * 65 + 5] = 0.35
    return truth


@pytest.fixture(scope="session")
def psf() -> np.ndarray:
    return gaussian_psf()


@pytest.fixture(scope="session")
def clean() -> np.ndarray:
    return satellites(DEGRADE_IMAGES, np.random.default_rng(0))


@pytest.fixture(scope="session")
def sensor():
    from rsobench.sim.degrade import SensorModel

    return SensorModel()


@pytest.fixture(scope="session")
def degraded(clean, psf, sensor) -> np.ndarray:
    """(32, 135, 240) float32 degraded frames, as the generator writes them."""
    from rsobench.sim.blur import BlurOperator
    from rsobench.sim.degrade import degrade_batch, effective_kernel

    blur = BlurOperator(effective_kernel(psf, sensor), FRAME)
    images, _ = degrade_batch(clean, blur, sensor, [np.random.default_rng(i) for i in range(len(clean))])
    return images


@pytest.fixture(scope="session")
def noise_sigma(degraded, sensor) -> np.ndarray:
    """The noise figure a recovery method is given (estimated from the frames)."""
    from rsobench.sim.degrade import estimate_noise_sigma

    return estimate_noise_sigma(degraded, sensor)


class TorchEnv:
    """torch with explicit threads on the device of ``--bench-device``."""

    def __init__(self, device, threads: int):
        import torch

        torch.set_num_threads(threads)
        self.device = device

    def sync(self) -> None:
        """Wait for the GPU's queued work (a no-op on the CPU), so that a timed call includes it."""
        import torch

        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def info(self, onednn: bool, deterministic_algorithms: bool) -> dict:
        import torch

        return {"device": str(self.device), "torch_threads": torch.get_num_threads(), "onednn": onednn,
                "deterministic_algorithms": deterministic_algorithms, "torch": str(torch.__version__)}

    @contextlib.contextmanager
    def mode(self, onednn: bool, deterministic_algorithms: bool):
        """oneDNN on or off and torch's deterministic algorithms, restored afterwards. Training
        as ``rsobench train`` runs it: deterministic algorithms always, oneDNN off with
        ``deterministic = true``; inference as ``rsobench evaluate``: torch's defaults."""
        import torch

        saved = torch.are_deterministic_algorithms_enabled(), torch.backends.mkldnn.enabled
        torch.use_deterministic_algorithms(deterministic_algorithms, warn_only=True)
        torch.backends.mkldnn.enabled = onednn
        try:
            yield
        finally:
            torch.use_deterministic_algorithms(saved[0])
            torch.backends.mkldnn.enabled = saved[1]


    def time_training_step(self, benchmark, rounds: int, model, settings, loss, onednn: bool) -> None:
        """Time one optimiser step of ``model`` (Adam inside Lookahead with ``settings``' lr,
        k and alpha, as ``rsobench train``) on the prepared batch that ``loss(model)`` scores."""
        import torch

        from rsobench.learn.lookahead import Lookahead

        optimizer = Lookahead(torch.optim.Adam(model.parameters(), lr=settings.lr), k=settings.lookahead_k,
                              alpha=settings.lookahead_alpha)
        model.train()

        def step():
            value = loss(model)
            optimizer.zero_grad()
            value.backward()
            optimizer.step()
            self.sync()

        with self.mode(onednn, deterministic_algorithms=True):
            benchmark.pedantic(step, rounds=rounds, warmup_rounds=1)


@pytest.fixture(scope="session")
def torch_env(request) -> TorchEnv:
    from rsobench.learn.train import resolve_device

    return TorchEnv(resolve_device(request.config.getoption("bench_device")),
                    request.config.getoption("bench_torch_threads") or usable_cores())
