"""Rigid-body and joint-space geometry, written once for every part of torchik (the torch backend).

Rotations, pose errors, the target frame of a partial target, the one joint wrap convention, projection onto the
joint limits, the pose feature and the rigid check. Batched over leading dimensions, unchecked (callers validate at
their edge), allocated like their inputs. The compiled (numba) counterparts of the same formulas live in
:mod:`torchik.geometry._kernels`, one function for each function here that a compiled kernel needs.

Conventions:
    - A rotation vector is axis times angle, the angle in ``[0, π]``.
    - A pose error is ``[p* − p; log(R* Rᵀ)]``: the translation and rotation that take the pose to the target,
      in the base frame.
    - Angles wrap into ``(upper − 2π, upper]``; with the default ``upper = π`` that is ``(−π, π]``, the range of
      :func:`wrap` and of :func:`joint_difference`.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = [
    "RIGID_TOL",
    "TWO_PI",
    "from_target_frame",
    "is_rigid",
    "joint_difference",
    "orthonormalize",
    "pose_error",
    "pose_feature",
    "project",
    "rigid_deviation",
    "rotation_exp",
    "rotation_log",
    "skew",
    "to_target_frame",
    "wrap",
]

TWO_PI = 2 * math.pi
RIGID_TOL = 1e-6
"""Largest deviation from a rigid transform that a pose target may have (orthonormality and the last row)."""

_AXIAL_ROW, _AXIAL_COL = (2, 0, 1), (1, 2, 0)


def skew(w: Tensor) -> Tensor:
    """The cross-product matrix ``[w]×`` of vectors ``w [..., 3] -> [..., 3, 3]`` (``[w]× v = w × v``)."""
    o = torch.zeros_like(w[..., 0])
    wx, wy, wz = w.unbind(-1)
    return torch.stack([o, -wz, wy, wz, o, -wx, -wy, wx, o], -1).reshape(*w.shape[:-1], 3, 3)


def rotation_log(rot: Tensor) -> Tensor:
    """Rotation vectors (axis times angle in ``[0, π]``) of rotation matrices ``[..., 3, 3] -> [..., 3]``.

    From the skew part of ``R``, whose axial vector is ``2 sin φ · axis``, and the trace ``1 + 2 cos φ``. Exact except
    at φ = π, where the skew part vanishes and the result is 0: a seed upside down from its target fails and the
    next one is tried.
    """
    v = (rot - rot.transpose(-1, -2))[..., _AXIAL_ROW, _AXIAL_COL]
    sin2 = v.norm(dim=-1, keepdim=True)
    cos2 = rot.diagonal(dim1=-2, dim2=-1).sum(-1, keepdim=True) - 1.0
    return v * (torch.atan2(sin2, cos2) / sin2.clamp_min(torch.finfo(rot.dtype).tiny))


def rotation_exp(w: Tensor) -> Tensor:
    """Rodrigues' rotation matrices of rotation vectors ``w [..., 3] -> [..., 3, 3]`` (exact, smooth at 0)."""
    angle2 = (w * w).sum(-1, keepdim=True)[..., None]
    angle = angle2.sqrt()
    small = angle2 < 1e-12
    safe = torch.where(small, torch.ones_like(angle), angle)
    a = torch.where(small, 1.0 - angle2 / 6.0, torch.sin(safe) / safe)
    b = torch.where(small, 0.5 - angle2 / 24.0, (1.0 - torch.cos(safe)) / (safe * safe))
    k = skew(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(k.shape)
    return eye + a * k + b * (k @ k)


def pose_error(rot: Tensor, pos: Tensor, goal: Tensor) -> Tensor:
    """Base-frame error ``[p* − p; log(R* Rᵀ)]`` of poses ``(rot [..., 3, 3], pos [..., 3])`` from targets
    ``goal [..., 4, 4]`` (or ``[..., 3, 4]``). ``[..., 6]``, unscaled."""
    return torch.cat([goal[..., :3, 3] - pos, rotation_log(goal[..., :3, :3] @ rot.transpose(-1, -2))], dim=-1)


def _frame_rows(rot: Tensor, vec: Tensor) -> Tensor:
    """Both 3-row halves of ``vec [B, 6, ...]`` multiplied by ``rot [B, 3, 3]``."""
    extra = vec.ndim - 2
    r = rot.reshape(*rot.shape, *([1] * extra))
    top = (r * vec[:, None, :3]).sum(2)
    bottom = (r * vec[:, None, 3:]).sum(2)
    return torch.cat([top, bottom], dim=1)


def to_target_frame(goal: Tensor, mask: Tensor, vec: Tensor) -> Tensor:
    """Rows of ``vec [B, 6, ...]`` (an error or a Jacobian) rotated into the target frame by ``R*ᵀ``, then masked
    (``mask [B, 6]``, 1 where a component is constrained): the form a partial target's error takes."""
    extra = vec.ndim - 2
    out = _frame_rows(goal[:, :3, :3].transpose(-1, -2), vec)
    return out * mask.reshape(*mask.shape, *([1] * extra))


def from_target_frame(goal: Tensor, mask: Tensor, vec: Tensor) -> Tensor:
    """The inverse of :func:`to_target_frame` on what the mask keeps: ``vec [B, 6, ...]`` masked, then rotated back
    into the base frame by ``R*``."""
    extra = vec.ndim - 2
    return _frame_rows(goal[:, :3, :3], vec * mask.reshape(*mask.shape, *([1] * extra)))


def wrap(theta: Tensor, upper: Tensor | float = math.pi) -> Tensor:
    """Angles taken modulo 2π into ``(upper − 2π, upper]`` (``(−π, π]`` by default). Broadcasts."""
    wrapped = upper - torch.remainder(upper - theta, TWO_PI)
    # remainder can round up to exactly 2π for inputs just above the window, which would land on its open end.
    return torch.where(wrapped > upper - TWO_PI, wrapped, wrapped + TWO_PI)


def joint_difference(a: Tensor, b: Tensor, angular: Tensor) -> Tensor:
    """``a − b``, for ``angular`` joints (revolute and continuous) taken modulo 2π into ``(−π, π]``. Broadcasts."""
    diff = a - b
    return torch.where(angular, wrap(diff), diff)


def project(theta: Tensor, lower: Tensor, upper: Tensor, continuous: Tensor | None = None) -> Tensor:
    """``theta [..., dof]`` onto the limits: continuous joints (``continuous [dof]`` True) wrapped into
    ``(upper − 2π, upper]``, then every joint clipped to ``[lower, upper]``."""
    if continuous is not None:
        theta = torch.where(continuous, wrap(theta, upper), theta)
    return torch.clamp(theta, lower, upper)


def pose_feature(pose: Tensor, length: float) -> Tensor:
    """``[p; length · r1; length · r2]`` of poses ``[..., 4, 4] -> [..., 9]``: the translation and the first two
    rotation columns scaled to metres (see :func:`torchik.data.pose_feature`, the checked public form)."""
    return torch.cat([pose[..., :3, 3], length * pose[..., :3, 0], length * pose[..., :3, 1]], dim=-1)


def rigid_deviation(pose: Tensor) -> tuple[Tensor, Tensor]:
    """How far poses ``[..., 4, 4]`` are from rigid transforms: ``(deviation [...], right_handed [...])``, the
    largest of ``|RᵀR − I|`` and ``|last row − (0 0 0 1)|``, and whether ``det R > 0``."""
    rot = pose[..., :3, :3]
    eye = torch.eye(3, dtype=pose.dtype, device=pose.device)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=pose.dtype, device=pose.device)
    dev = (rot.transpose(-1, -2) @ rot - eye).abs().amax(dim=(-2, -1))
    last = (pose[..., 3, :] - bottom).abs().amax(dim=-1)
    right_handed = (torch.cross(rot[..., 0], rot[..., 1], dim=-1) * rot[..., 2]).sum(-1) > 0
    return torch.maximum(dev, last), right_handed


def is_rigid(pose: Tensor, tol: float = RIGID_TOL) -> Tensor:
    """Whether each pose ``[..., 4, 4]`` is a finite rigid transform within ``tol``. ``[...]``, bool."""
    dev, right_handed = rigid_deviation(pose)
    return torch.isfinite(pose).all(dim=-1).all(dim=-1) & (dev <= tol) & right_handed


def orthonormalize(pose: Tensor) -> Tensor:
    """The nearest rigid transform of each (rounded or slightly skewed) pose: rotation by SVD, last row 0 0 0 1.

    The rotation becomes ``U Vᵀ`` of ``R = U Σ Vᵀ`` (the orthonormal matrix nearest in the Frobenius norm), with the
    sign of the last singular direction flipped where that is needed for det +1; the translation is kept.

    Args:
        pose: Homogeneous transforms.

    Returns:
        Rigid transforms, same shape and dtype.

    Shape:
        - pose: ``[..., 4, 4]``
        - output: ``[..., 4, 4]``

    Raises:
        TypeError: For a non-tensor or a non-floating-point tensor.
        ValueError: For a wrong shape or non-finite values.
    """
    if not isinstance(pose, Tensor) or not pose.is_floating_point():
        kind = pose.dtype if isinstance(pose, Tensor) else type(pose).__name__
        raise TypeError(f"orthonormalize: pose must be a floating-point tensor, got {kind}")
    if pose.ndim < 2 or pose.shape[-2:] != (4, 4):
        raise ValueError(f"orthonormalize: pose must have shape [..., 4, 4], got {tuple(pose.shape)}")
    if not bool(torch.isfinite(pose).all()):
        raise ValueError("orthonormalize: pose contains NaN or inf")
    u, _, vh = torch.linalg.svd(pose[..., :3, :3])
    sign = torch.sign(torch.linalg.det(u @ vh))
    u = torch.cat([u[..., :2], u[..., 2:] * sign[..., None, None]], dim=-1)
    out = torch.zeros_like(pose)
    out[..., :3, :3] = u @ vh
    out[..., :3, 3] = pose[..., :3, 3]
    out[..., 3, 3] = 1.0
    return out
