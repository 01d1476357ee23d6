"""Rotation representations for pose heads: network outputs to rotation matrices, and losses.

A pose head outputs ``size`` numbers per image; :func:`to_rotation` maps them to a
rotation matrix (body to camera, the label of record ``R``):

- ``"svd"`` (9 numbers): special orthogonalisation by SVD, ``R = U diag(1, 1, det(U V^T))
  V^T`` of the 3x3 output (Levinson et al. 2020), the paper's head, through
  ``roma.special_procrustes`` (a stable backward);
- ``"6d"`` (6): Gram-Schmidt of two 3-vectors, the first two columns of ``R`` (Zhou et
  al. 2019), through ``roma.special_gramschmidt``;
- ``"quat"`` (4): a unit quaternion (scalar first, as the index's ``qw, qx, qy, qz``),
  normalised;
- ``"euler"`` (3): XYZ extrinsic Euler angles in radians (scipy's ``from_euler('xyz')``),
  the representation the paper's text suspects of its largest errors.

:func:`rotation_loss` is the squared Frobenius distance to the label for ``svd`` and
``6d`` (the paper's loss), ``min(||q - q*||^2, ||q + q*||^2)`` for ``quat`` (``q`` and
``-q`` are the same rotation), and the squared error of the angles for ``euler``.
:func:`to_rotation` and :func:`rotation_loss` run in float32 outside any autocast,
whatever precision the network ran in.

References
----------
Levinson, J. et al. (2020), An analysis of SVD for deep rotation estimation, NeurIPS.
Zhou, Y., Barnes, C., Lu, J., Yang, J. & Li, H. (2019), On the continuity of rotation
representations in neural networks, CVPR.
Brégier, R. (2021), Deep regression on manifolds: a 3D rotation case study, 3DV (roma).
"""

from __future__ import annotations

import functools

import roma
import torch

from ..errors import SpecError

SIZES = {"svd": 9, "6d": 6, "quat": 4, "euler": 3}


def check_representation(name: str) -> int:
    """The output size of a representation, or SpecError."""
    if name not in SIZES:
        raise SpecError("rotation", name, f"one of {', '.join(SIZES)}")
    return SIZES[name]


def _wxyz_to_xyzw(q: torch.Tensor) -> torch.Tensor:
    return torch.cat([q[..., 1:], q[..., :1]], dim=-1)


def _xyzw_to_wxyz(q: torch.Tensor) -> torch.Tensor:
    return torch.cat([q[..., 3:], q[..., :3]], dim=-1)


def _in_float32(function):
    """``function(output, ...)`` outside any autocast, on ``output`` in float32 (or wider):
    the rotation maths of a head (an SVD, its products) runs in full precision even when
    the network ran in bfloat16 (``precision = "bf16"``)."""

    @functools.wraps(function)
    def wrapper(output: torch.Tensor, *args):
        with torch.autocast(output.device.type, enabled=False):
            return function(output.to(torch.promote_types(output.dtype, torch.float32)), *args)

    return wrapper


@_in_float32
def to_rotation(output: torch.Tensor, representation: str) -> torch.Tensor:
    """(N, size) head outputs -> (N, 3, 3) rotation matrices (differentiable)."""
    size = check_representation(representation)
    if output.shape[-1] != size:
        raise SpecError("output", f"shape {tuple(output.shape)}", f"(N, {size}) for rotation = {representation!r}")
    if representation == "svd":
        return roma.special_procrustes(output.reshape(-1, 3, 3))
    if representation == "6d":
        return roma.special_gramschmidt(output.reshape(-1, 2, 3).transpose(-1, -2))
    if representation == "quat":
        q = output / output.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        return roma.unitquat_to_rotmat(_wxyz_to_xyzw(q))
    return roma.euler_to_rotmat("xyz", output)


def from_rotation(rotation: torch.Tensor, representation: str) -> torch.Tensor:
    """(N, 3, 3) rotations -> (N, size): what a head of that representation should output."""
    check_representation(representation)
    if representation == "svd":
        return rotation.reshape(-1, 9)
    if representation == "6d":
        return rotation[..., :2].transpose(-1, -2).reshape(-1, 6)
    if representation == "quat":
        q = _xyzw_to_wxyz(roma.rotmat_to_unitquat(rotation))
        return torch.where(q[..., :1] < 0, -q, q)         # qw >= 0, as in the index
    return roma.rotmat_to_euler("xyz", rotation)


@_in_float32
def rotation_loss(output: torch.Tensor, rotation: torch.Tensor, representation: str) -> torch.Tensor:
    """Mean training loss of (N, size) outputs against (N, 3, 3) labels (see the module docstring)."""
    if representation in ("svd", "6d"):
        return ((to_rotation(output, representation) - rotation) ** 2).sum(dim=(-2, -1)).mean()
    target = from_rotation(rotation, representation)
    if representation == "quat":
        q = output / output.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        return torch.minimum(((q - target) ** 2).sum(-1), ((q + target) ** 2).sum(-1)).mean()
    check_representation(representation)
    return ((output - target) ** 2).sum(-1).mean()
