"""Orientation sets, rotation groups and split assignment.

Conventions (see the README): ``R_obj = scipy Rotation.from_euler('xyz', euler)`` maps the
object's body frame to the Blender world (extrinsic x, then y, then z, the angles given to
Blender's ``rotation_euler`` in mode ``'XYZ'``). The pose label is
``R = R_cam_world @ R_obj``.

The paper's 24 x 24 x 24 Euler grid holds only ~6,400 distinct rotations among 13,824
poses; samples with the same rotation share a ``rotation_group`` so that a grouped split
never puts one rotation in two splits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ..errors import require
from ..seeds import STREAM_ORIENTATIONS, STREAM_SPLITS, dataset_rng

SPLITS = ("train", "val", "test")
# Two rotations closer than this (quaternion chordal distance) are the same rotation.
SAME_ROTATION_TOL = 1e-6


@dataclass(frozen=True)
class OrientationSpec:
    """The set of object orientations.

    ``kind = "euler-grid"``: XYZ Euler angles ``k * 360 / steps`` per axis (``steps`` one
    number, or three for x, y, z), as the paper's 24 x 24 x 24 grid. Such a grid repeats
    rotations; rsobench groups them (see :func:`rotation_groups`).
    ``kind = "uniform"``: ``count`` rotations drawn uniformly on SO(3) from the spec seed.
    """

    kind: str = "uniform"
    steps: tuple[int, int, int] | None = None
    count: int | None = None

    def validate(self) -> None:
        require(self.kind in ("euler-grid", "uniform"), "orientations.kind", self.kind,
               "one of 'euler-grid', 'uniform'")
        if self.kind == "euler-grid":
            require(self.steps is not None, "orientations.steps", None,
                   "required for kind = 'euler-grid': steps per axis (one integer or three)")
            require(self.count is None, "orientations.count", self.count,
                   "only for kind = 'uniform'; the grid size follows from steps")
            for s in self.steps:
                require(1 <= s <= 360, "orientations.steps", list(self.steps),
                       "integers from 1 to 360")
        else:
            require(self.count is not None, "orientations.count", None,
                   "required for kind = 'uniform': the number of rotations")
            require(self.steps is None, "orientations.steps", self.steps,
                   "only for kind = 'euler-grid'")
            require(1 <= self.count <= 1_000_000, "orientations.count", self.count,
                   "an integer from 1 to 1000000")

    @property
    def size(self) -> int:
        """Number of samples the set holds."""
        if self.kind == "euler-grid":
            return self.steps[0] * self.steps[1] * self.steps[2]
        return self.count


@dataclass(frozen=True)
class SplitSpec:
    """Train/val/test fractions and how samples are assigned.

    ``method = "grouped"`` (default) assigns whole rotation groups, so no rotation is in
    two splits. ``method = "random"`` assigns samples independently as the paper did; the
    same rotation then lands in train and test, so it is flagged in the manifest.
    """

    train: float = 0.8
    val: float = 0.1
    test: float = 0.1
    method: str = "grouped"

    def validate(self) -> None:
        for name in ("train", "val", "test"):
            value = getattr(self, name)
            require(0 <= value <= 1, f"splits.{name}", value, "a fraction from 0 to 1")
        total = self.train + self.val + self.test
        require(abs(total - 1) < 1e-9, "splits", [self.train, self.val, self.test],
               f"train + val + test must sum to 1 (they sum to {total:g})")
        require(self.method in ("grouped", "random"), "splits.method", self.method,
               "one of 'grouped', 'random'")

    @property
    def fractions(self) -> dict[str, float]:
        return {"train": self.train, "val": self.val, "test": self.test}


def orientation_set(spec: OrientationSpec, root_seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Euler angles and body-to-world rotation matrices of an orientation set.

    Returns
    -------
    euler : (N, 3) float64
        XYZ Euler angles in radians, as given to Blender.
    rotation : (N, 3, 3) float64
        ``Rotation.from_euler('xyz', euler).as_matrix()``.

    For ``euler-grid`` the angles are the set and the matrices follow from them; for
    ``uniform`` the rotations are drawn (Shoemake's method, via scipy) and the angles are
    derived from them.
    """
    if spec.kind == "euler-grid":
        axes = [np.arange(n) * (2 * np.pi / n) for n in spec.steps]
        ex, ey, ez = np.meshgrid(*axes, indexing="ij")
        euler = np.stack([ex.ravel(), ey.ravel(), ez.ravel()], axis=1)
        rotation = Rotation.from_euler("xyz", euler)
    else:
        rotation = Rotation.random(spec.count, random_state=dataset_rng(root_seed, STREAM_ORIENTATIONS))
        euler = rotation.as_euler("xyz")
    return euler, rotation.as_matrix()


def canonical_quaternions(matrices: np.ndarray) -> np.ndarray:
    """Unit quaternions (qw, qx, qy, qz) of rotation matrices, scalar first, ``qw >= 0``.

    At ``qw == 0`` the first non-zero component is made positive (scipy's canonical form).
    """
    q = Rotation.from_matrix(matrices).as_quat(canonical=True)
    return q[..., [3, 0, 1, 2]]


def rotation_groups(matrices: np.ndarray, tol: float = SAME_ROTATION_TOL) -> np.ndarray:
    """Group id per sample: equal exactly for samples with the same rotation.

    Rotations are compared by their quaternions (q and -q are the same rotation), with
    a tolerance far below any grid step. Ids count from 0 in order of first appearance.
    """
    q = Rotation.from_matrix(matrices).as_quat()
    n = len(q)
    both = np.concatenate([q, -q])
    pairs = cKDTree(both).query_pairs(tol, output_type="ndarray")
    rows, cols = pairs[:, 0] % n, pairs[:, 1] % n
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    _, first = np.unique(labels, return_index=True)
    order = np.empty(len(first), dtype=np.int64)
    order[np.argsort(first)] = np.arange(len(first))
    return order[labels]


def duplicate_statistics(groups: np.ndarray) -> dict:
    """How often rotations repeat: counts for the manifest."""
    sizes = np.bincount(groups)
    return {
        "samples": int(len(groups)),
        "distinct_rotations": int(len(sizes)),
        "samples_sharing_a_rotation": int(sizes[sizes > 1].sum()),
        "max_samples_per_rotation": int(sizes.max()) if len(sizes) else 0,
        "group_size_histogram": {str(k): int(v) for k, v in zip(*np.unique(sizes, return_counts=True))},
    }


def assign_splits(groups: np.ndarray, spec: SplitSpec, root_seed: int) -> np.ndarray:
    """Split name per sample.

    ``grouped``: rotation groups in a seeded random order fill train, then val, then test
    up to their fractions of the samples, so no rotation is in two splits. ``random``:
    samples in a seeded random order, as the paper did (rotations then leak across splits).
    """
    rng = dataset_rng(root_seed, STREAM_SPLITS)
    n = len(groups)
    bounds = np.cumsum([spec.train, spec.val]) * n
    if spec.method == "random":
        position = np.empty(n)
        position[rng.permutation(n)] = np.arange(n)
    else:
        sizes = np.bincount(groups)
        order = rng.permutation(len(sizes))
        start = np.empty(len(sizes))
        start[order] = np.cumsum(sizes[order]) - sizes[order]
        position = start[groups]
    names = np.array(SPLITS, dtype=object)
    return names[np.searchsorted(bounds, position, side="right")]


def split_leakage(groups: np.ndarray, splits: np.ndarray) -> dict:
    """How much the splits share rotations: groups in two or more splits, and the share of
    val and test samples whose rotation is also in train (0 for a grouped split)."""
    splits = np.asarray(splits)
    train_groups = set(groups[splits == "train"].tolist())
    per_group = {}
    for g, s in zip(groups.tolist(), splits.tolist()):
        per_group.setdefault(g, set()).add(s)
    leak = {"rotations_in_several_splits": sum(len(s) > 1 for s in per_group.values())}
    for name in ("val", "test"):
        members = groups[splits == name]
        seen = np.array([g in train_groups for g in members.tolist()], dtype=bool)
        leak[f"{name}_samples_with_rotation_in_train"] = float(seen.mean()) if len(seen) else 0.0
    return leak
