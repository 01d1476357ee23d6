"""The two method protocols, and how the harness reads what a method returns.

A **recovery** method maps degraded images to estimates of the clean ones::

    class MyRecovery:
        task = "recovery"
        params = {}                              # what the record stores
        def restore(self, images, psf, noise_sigma):
            return restored                       # or (restored, info)

``images`` is (N, H, W) float (the sky background included), ``psf`` the deconvolution
kernel (odd, centred, sums to 1), ``noise_sigma`` (N,) per-pixel noise standard
deviations as an observer estimates them (or the true ones in the ``oracle`` noise
mode). It returns (N, H, W) images on the photometric scale of the clean images, or
``(images, info)`` with ``info`` a dict of per-image arrays (length N, or (N, k) for a
path per image) that go into the per-sample results. Methods keep no state between
calls: ``info`` is returned, not left on the instance.

A **pose** method maps images to rotation matrices::

    class MyPose:
        task = "pose"
        params = {}
        def predict(self, images):
            return rotations                      # (N, 3, 3), body to camera

``rotations`` are the label of record ``R`` (``p_cam = R p_obj + t``; OpenCV camera
frame). ``predict`` is called once per split with all its images, so a method may batch
as it likes and a seeded method gives the same answer however the harness is run. A pose
method may also have ``fit(images, rotations)``: the harness then calls it first, with
the train split's images of the same recovery variant and their labels ``R`` (the
``nearest-train`` control); trained networks load a checkpoint instead.

A method whose class has ``resolve_params(params, dataset, manifest, condition,
recovery=None)`` gets its parameters filled in by the harness before it is made (the
learned methods find their default checkpoint this way; ``recovery`` names the recovery
variant a pose method sees: ``{"name", "label"}``).

A class without ``task`` is taken as recovery if it has ``restore`` and as pose if it
has ``predict``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import SpecError

TASKS = ("recovery", "pose")
ENTRY = {"recovery": "restore", "pose": "predict"}


@runtime_checkable
class RecoveryMethod(Protocol):
    """A method with ``restore(images, psf, noise_sigma)``."""

    params: dict

    def restore(self, images: np.ndarray, psf: np.ndarray, noise_sigma: np.ndarray):
        ...


@runtime_checkable
class PoseMethod(Protocol):
    """A method with ``predict(images) -> (N, 3, 3)`` rotations, body to camera."""

    params: dict

    def predict(self, images: np.ndarray) -> np.ndarray:
        ...


def method_task(method, name: str = "method") -> str:
    """``"recovery"`` or ``"pose"``: the method's declared ``task``, else what it implements."""
    task = getattr(method, "task", None)
    if task is None:
        has = [t for t, entry in ENTRY.items() if callable(getattr(method, entry, None))]
        if len(has) != 1:
            raise SpecError("method", name, "a class with restore(images, psf, noise_sigma) (recovery) "
                                            "or predict(images) (pose)")
        return has[0]
    if task not in TASKS:
        raise SpecError(f"{name}.task", task, "'recovery' or 'pose'")
    if not callable(getattr(method, ENTRY[task], None)):
        raise SpecError("method", name, f"a {task} method with {ENTRY[task]}(...)")
    return task


def restore_output(output, shape: tuple[int, ...]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Split what ``restore`` returned into (images, per-image info).

    The images are not checked here (the harness marks images that are non-finite or of
    the wrong shape as failed); ``info`` values must have one entry per image.
    """
    if isinstance(output, tuple) and len(output) == 2 and isinstance(output[1], dict):
        images, info = output
    else:
        images, info = output, {}
    n = shape[0]
    checked = {}
    for key, values in info.items():
        values = np.asarray(values)
        if values.ndim == 0 or values.shape[0] != n:
            raise SpecError(f"restore info[{key!r}]", f"shape {values.shape}", f"one value per image ({n})")
        checked[key] = values
    return np.asarray(images), checked
