"""Rigid-body and joint-space geometry, written once for every part of torchik (the torch backend).

Rotations, pose errors, the target frame of a partial target, the one joint wrap convention, projection onto the
joint limits, the pose feature and the rigid check. Batched over leading dimensions, unchecked (callers validate at
their edge), allocated like their inputs. The compiled (numba) counterparts of the same formulas live in
:mod:`torchik.geometry._kernels`, one function for each function here that a compiled kernel needs.

Conventions:
    - A rotation vector is axis times angle, the angle in ``[0, π]``.
    - A pose error is ``[p* − p; log(R* Rᵀ)]``: the translation and rotation that take the pose to the target,
      in the base frame.
    - A partial target's rotation error (the target frame of :func:`to_target_frame`, ``mask`` over
      ``(x, y, z, rx, ry, rz)``) depends on how many rotation components the mask constrains
      (:func:`rotation_mode`): all three or none, the masked components of ``R*ᵀ log(R* Rᵀ)``; two (axis ``k`` free),
      the *swing* of the tool's axis ``k``, ``φ a`` with ``φ`` the angle between the current axis ``u = R*ᵀ R e_k``
      and the target's ``e_k`` and ``a = (u × e_k) / |u × e_k|`` (zero exactly when the axes agree, whatever the
      spin about them); one (axis ``k`` constrained), the *twist* about axis ``k``, ``ψ e_k`` with
      ``ψ = atan2(E_ij − E_ji, E_ii + E_jj)``, ``E = R*ᵀ R``, ``(i, j, k)`` cyclic (the angle about the axis from the
      current pose to the target's, in ``(−π, π]``).
    - Angles wrap into ``(upper − 2π, upper]``; with the default ``upper = π`` that is ``(−π, π]``, the range of
      :func:`wrap` and of :func:`joint_difference`.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = [
    "RIGID_TOL",
    "SWING",
    "TWIST",
    "TWO_PI",
    "from_target_frame",
    "is_rigid",
    "joint_difference",
    "orthonormalize",
    "partial_error",
    "partial_jacobian",
    "pose_error",
    "pose_feature",
    "project",
    "rigid_deviation",
    "rotation_exp",
    "rotation_log",
    "rotation_mode",
    "skew",
    "to_target_frame",
    "wrap",
]

TWO_PI = 2 * math.pi
RIGID_TOL = 1e-6
"""Largest deviation from a rigid transform that a pose target may have (orthonormality and the last row)."""

_AXIAL_ROW, _AXIAL_COL = (2, 0, 1), (1, 2, 0)
SWING, TWIST = 1, 2
"""Codes of :func:`rotation_mode`: a partial target's rotation error is the swing of a tool axis, or the twist about
one (0: the masked rotation log)."""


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


def rotation_mode(mask: Tensor) -> tuple[Tensor, Tensor]:
    """How a partial target's rotation is compared: ``(mode [...], axis [...])`` of masks ``[..., 6]``.

    Two constrained rotation components: :data:`SWING`, ``axis`` the free one (the direction of that tool axis is
    constrained, the spin about it is free: ``[1, 1, 1, 1, 1, 0]`` is the tool z axis). One: :data:`TWIST`, ``axis``
    the constrained one (``[1, 1, 1, 0, 0, 1]``: the rotation about the tool z axis). None or all three: 0, the masked
    rotation log. ``axis`` is 0 where ``mode`` is 0.
    """
    r = mask[..., 3:] != 0
    n = r.sum(-1)
    swing, twist = n == 2, n == 1
    mode = torch.where(swing, SWING, torch.where(twist, TWIST, 0))
    axis = torch.where(swing, (~r).to(torch.uint8).argmax(-1), torch.where(twist, r.to(torch.uint8).argmax(-1), 0))
    return mode, axis


def _axes(goal: Tensor, rot: Tensor, axis: Tensor) -> tuple[Tensor, ...]:
    """``E = R*ᵀ R [B, 3, 3]``, the current axis ``k`` in the target frame ``u [B, 3]``, ``e_k [B, 3]`` and the
    cyclic ``i, j [B]`` of ``axis = k [B]``."""
    e = goal[:, :3, :3].transpose(-1, -2) @ rot
    ek = torch.nn.functional.one_hot(axis, 3).to(rot.dtype)
    u = (e * ek[:, None, :]).sum(-1)
    return e, u, ek, (axis + 1) % 3, (axis + 2) % 3


def _axis_error(goal: Tensor, rot: Tensor, mode: Tensor, axis: Tensor) -> Tensor:
    """The swing ``φ a`` or twist ``ψ e_k`` (module conventions) of poses ``rot [B, 3, 3]`` from targets, in the
    target frame, per ``mode`` (0 where ``mode`` is 0). ``[B, 3]``."""
    e, u, ek, i, j = _axes(goal, rot, axis)
    c = torch.linalg.cross(u, ek, dim=-1)
    sin = c.norm(dim=-1, keepdim=True)
    cos = (u * ek).sum(-1, keepdim=True)
    swing = c * (torch.atan2(sin, cos) / sin.clamp_min(torch.finfo(rot.dtype).tiny))
    # axes exactly opposite: every perpendicular axis is a geodesic; take the target's next one (e_i)
    opposite = (sin == 0) & (cos < 0)
    swing = torch.where(opposite, math.pi * torch.nn.functional.one_hot(i, 3).to(rot.dtype), swing)
    rows = torch.arange(rot.shape[0], device=rot.device)
    psi = torch.atan2(e[rows, i, j] - e[rows, j, i], e[rows, i, i] + e[rows, j, j])
    out = torch.where((mode == SWING)[:, None], swing, psi[:, None] * ek)
    return torch.where((mode == 0)[:, None], 0.0, out)


def partial_error(goal: Tensor, rot: Tensor, mask: Tensor, err: Tensor) -> Tensor:
    """A partial target's error from the base-frame error ``err [B, 6]`` (:func:`pose_error`, positions scaled or
    not) of poses ``rot [B, 3, 3]``: :func:`to_target_frame`, the rotation half replaced by the swing or twist where
    :func:`rotation_mode` says so (module conventions), masked. ``[B, 6]``."""
    out = to_target_frame(goal, mask, err)
    mode, axis = rotation_mode(mask)
    if not bool(mode.any()):
        return out
    rot_part = torch.where((mode == 0)[:, None], out[:, 3:], _axis_error(goal, rot, mode, axis) * mask[:, 3:])
    return torch.cat([out[:, :3], rot_part], dim=1)


def partial_jacobian(goal: Tensor, rot: Tensor, mask: Tensor, jac: Tensor) -> Tensor:
    """The rows of :func:`partial_error` for a geometric Jacobian ``jac [B, 6, dof]`` (base frame, the linear
    velocity's rows scaled or not) at poses ``rot [B, 3, 3]``, masked: the error's first-order change is ``−J dθ``.

    The swing's rows are the angular rows ``Jω`` in the target frame projected off the current axis,
    ``(I − u uᵀ) R*ᵀ Jω``: exact at zero swing (the rows that the masked log gives there); at any swing, the angular
    velocity that these rows map onto the error turns the axis along the great circle onto the target's. The twist's
    row is its exact derivative, ``−gᵀ R*ᵀ Jω`` with ``g = (d (y × e_i − x × e_j) − n (x × e_i + y × e_j)) /
    (n² + d²)``, ``x, y`` the current axes ``i, j`` in the target frame, ``n, d`` the numerator and denominator of
    ``ψ``. ``[B, 6, dof]``.
    """
    mode, axis = rotation_mode(mask)
    if not bool(mode.any()):
        return to_target_frame(goal, mask, jac)
    ones = torch.cat([mask[:, :3], torch.ones_like(mask[:, 3:])], dim=1)
    out = to_target_frame(goal, ones, jac)
    jw = out[:, 3:]
    e, u, ek, i, j = _axes(goal, rot, axis)
    swing = jw - u[:, :, None] * (u[:, None, :] @ jw)
    rows = torch.arange(rot.shape[0], device=rot.device)
    x, y = e[rows, :, i], e[rows, :, j]
    ei, ej = torch.nn.functional.one_hot(i, 3).to(rot.dtype), torch.nn.functional.one_hot(j, 3).to(rot.dtype)
    n = e[rows, i, j] - e[rows, j, i]
    d = e[rows, i, i] + e[rows, j, j]
    cross = torch.linalg.cross
    g = d[:, None] * (cross(y, ei, dim=-1) - cross(x, ej, dim=-1)) - n[:, None] * (
        cross(x, ei, dim=-1) + cross(y, ej, dim=-1))
    g = g / (n * n + d * d).clamp_min(torch.finfo(rot.dtype).tiny)[:, None]
    twist = -ek[:, :, None] * (g[:, None, :] @ jw)
    rot_rows = torch.where((mode == SWING)[:, None, None], swing, twist)
    rot_rows = torch.where((mode == 0)[:, None, None], jw, rot_rows) * mask[:, 3:, None]
    return torch.cat([out[:, :3], rot_rows], dim=1)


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
