"""Built-in pose methods that need no training: the chance and template-matching controls,
and the object-centred crops that every pose method here sees.

Learned pose methods (ResNet + SVD) come with :mod:`rsobench.learn.pose`.
"""

from __future__ import annotations

import numpy as np

from ..errors import SpecError, check_number

MAD_TO_SIGMA = 1.4826


def object_centres(images: np.ndarray, threshold_sigma: float = 3.0) -> np.ndarray:
    """(N, 2) centres (row, column) of the object in each image, from the image alone.

    The intensity centroid of what stands ``threshold_sigma`` robust standard deviations
    (median absolute deviation) above the median, the sky; the frame's centre where
    nothing does. Works on degraded and restored images alike: no label is used.
    """
    images = np.asarray(images, dtype=np.float64)
    n, h, w = images.shape
    sky = np.median(images, axis=(1, 2), keepdims=True)
    sigma = MAD_TO_SIGMA * np.median(np.abs(images - sky), axis=(1, 2), keepdims=True)
    weights = np.clip(images - sky - threshold_sigma * sigma, 0, None)
    total = weights.sum(axis=(1, 2))
    safe = np.where(total > 0, total, 1)
    rows = (weights.sum(axis=2) * np.arange(h)).sum(axis=1) / safe
    cols = (weights.sum(axis=1) * np.arange(w)).sum(axis=1) / safe
    rows[total <= 0], cols[total <= 0] = (h - 1) / 2, (w - 1) / 2
    return np.stack([rows, cols], axis=1)


def apparent_spans(manifest: dict, rows=None) -> np.ndarray:
    """The object's apparent span in pixels: its size (the largest face diagonal of its
    bounding box, the manifest's ``geometry.object_span_px`` at the dataset's range) over
    each sample's ``range_m``, or the dataset's one value (shape (1,)) without ``rows``.

    What an observer knows without the image's label: the range from the orbit and the
    object's size from its catalogue entry.
    """
    geometry = manifest.get("geometry") or {}
    if not geometry.get("object_span_px") or not geometry.get("range_m"):
        raise SpecError("manifest geometry", sorted(geometry), "object_span_px and range_m (a dataset of "
                                                               "rsobench generate)")
    span, range_m = float(geometry["object_span_px"]), float(geometry["range_m"])
    if rows is None or "range_m" not in getattr(rows, "columns", ()):
        return np.full(1 if rows is None else len(rows), span)
    return span * range_m / rows["range_m"].to_numpy(np.float64)


def centred_crops(images: np.ndarray, size: int, centres: np.ndarray) -> np.ndarray:
    """(N, size, size) squares centred (to the nearest pixel) on ``centres`` (N, 2); where
    a square leaves the frame it is filled with the image's median (the sky)."""
    images = np.asarray(images)
    n, h, w = images.shape
    out = np.empty((n, size, size), dtype=images.dtype)
    for k in range(n):
        y0 = int(round(centres[k, 0] - (size - 1) / 2))
        x0 = int(round(centres[k, 1] - (size - 1) / 2))
        out[k] = np.median(images[k])
        ys, xs = slice(max(y0, 0), min(y0 + size, h)), slice(max(x0, 0), min(x0 + size, w))
        if ys.start < ys.stop and xs.start < xs.stop:
            out[k, ys.start - y0:ys.stop - y0, xs.start - x0:xs.stop - x0] = images[k, ys, xs]
    return out


class RandomRotation:
    """Control: rotations drawn uniformly on SO(3), whatever the image (seeded).

    Its expected geodesic error against any fixed rotation is ``pi/2 + 2/pi`` = 2.21 rad
    (the angle of a uniform rotation has density ``(1 - cos t) / pi`` on [0, pi]).

    Parameters
    ----------
    seed : int
        Seed of the draws: the same seed and number of images give the same rotations.
    """

    name = "random"
    task = "pose"
    description = "Uniform random rotations (chance)"

    def __init__(self, seed: int = 0):
        self.params = {"seed": check_number("seed", seed, 0, 2**63 - 1, integer=True)}

    def predict(self, images) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        n = len(np.asarray(images))
        rng = np.random.default_rng(self.params["seed"])
        return Rotation.random(n, random_state=rng).as_matrix()


class NearestTrain:
    """Control without learning: the rotation of the most similar training image.

    Similarity is the normalised cross-correlation (zero-mean, unit-norm dot product) of
    object-centred ``crop_px`` squares (0 = whole frames); the harness calls :meth:`fit`
    with the train split's images of the same recovery variant. On a split without
    shared rotations it measures what template matching gets for the training set's
    density of rotations; on the paper's random split, what the leakage alone is worth.

    Parameters
    ----------
    crop_px : int
        Side of the object-centred squares compared (0 = whole frames).
    train_samples : int
        Keep only this nested subset of the training images given to :meth:`fit` (the one
        a learned method with the same ``train_samples`` sees,
        :func:`~rsobench.dataset.layout.nested_subset`); 0 = all.
    """

    name = "nearest-train"
    task = "pose"
    description = "Rotation of the most similar training image (normalised cross-correlation)"

    def __init__(self, crop_px: int = 96, train_samples: int = 0):
        self.params = {"crop_px": check_number("crop_px", crop_px, 0, 4096, integer=True),
                       "train_samples": check_number("train_samples", train_samples, 0, 10**9, integer=True)}
        self._templates: np.ndarray | None = None
        self._rotations: np.ndarray | None = None

    def _vectors(self, images) -> np.ndarray:
        images = np.asarray(images, dtype=np.float32)
        if self.params["crop_px"]:
            images = centred_crops(images, self.params["crop_px"], object_centres(images))
        flat = images.reshape(len(images), -1)
        flat = flat - flat.mean(axis=1, keepdims=True)
        return flat / np.maximum(np.linalg.norm(flat, axis=1, keepdims=True), 1e-12)

    def fit(self, images, rotations) -> "NearestTrain":
        """Keep the normalised templates of the training images and their rotations ``R``
        (of the first ``train_samples`` in the nested order, when that is set)."""
        from ..dataset.layout import nested_subset

        rotations = np.asarray(rotations, dtype=np.float64)
        if len(rotations) != len(images) or rotations.shape[1:] != (3, 3) or not len(rotations):
            raise SpecError("fit", f"{len(images)} images, rotations of shape {rotations.shape}",
                            "one (3, 3) rotation per training image, at least one")
        kept = nested_subset(len(rotations), self.params["train_samples"])
        images, rotations = np.asarray(images)[kept], rotations[kept]
        self._templates, self._rotations = self._vectors(images), rotations
        return self

    def predict(self, images) -> np.ndarray:
        if self._templates is None:
            raise SpecError("nearest-train", "not fitted", "fit(train_images, train_rotations) before predict")
        best = np.argmax(self._vectors(images) @ self._templates.T, axis=1)
        return self._rotations[best].copy()
