"""Validation at the edge of :mod:`torchik.ik`: targets, masks, joint seeds. Each raises one TypeError or ValueError
that names the function and the argument."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["RIGID_TOL", "check_mask", "check_pose_targets", "check_theta", "position_targets"]

RIGID_TOL = 1e-6
"""Largest deviation from orthonormality (``|RᵀR − I|``) and from the last row ``0 0 0 1`` a target may have (float64;
``100 ε`` of lower precisions when that is larger). :func:`torchik.robots.orthonormalize` repairs a rounded pose."""

POSITION_MASK = (1.0, 1.0, 1.0, 0.0, 0.0, 0.0)


def _rigid_tol(dtype: torch.dtype) -> float:
    return max(RIGID_TOL, 100 * torch.finfo(dtype).eps)


def check_pose_targets(target: object, owner: str) -> None:
    """Raise unless ``target`` is a finite floating-point ``[..., 4, 4]`` rigid transform (float32 or float64)."""
    if not isinstance(target, Tensor):
        raise TypeError(f"{owner}: target must be a torch.Tensor, got {type(target).__name__}")
    if not target.is_floating_point():
        raise TypeError(f"{owner}: target must be a floating-point tensor, got {target.dtype}")
    if target.dtype not in (torch.float32, torch.float64):
        raise TypeError(
            f"{owner}: target must be float32 or float64, got {target.dtype} (convert with target.float())"
        )
    if target.ndim < 2 or target.shape[-2:] != (4, 4):
        raise ValueError(f"{owner}: target poses must have shape [..., 4, 4] (or positions [..., 3]), got {tuple(target.shape)}")
    if target.numel() == 0:
        return
    if target.device.type == "cpu" and target.numel() <= 16 * 4096:
        # The same tests in NumPy: a handful of torch calls on a 4x4 cost ~0.2 ms at batch 1, NumPy's a tenth.
        _check_rigid_numpy(target.detach().numpy().reshape(-1, 4, 4), _rigid_tol(target.dtype), owner)
        return
    if not bool(torch.isfinite(target).all()):
        raise ValueError(f"{owner}: target contains NaN or inf; expected finite poses")
    tol = _rigid_tol(target.dtype)
    rot = target[..., :3, :3]
    eye = torch.eye(3, dtype=target.dtype, device=target.device)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=target.dtype, device=target.device)
    dev = (rot.transpose(-1, -2) @ rot - eye).abs().amax(dim=(-2, -1))
    right_handed = (torch.cross(rot[..., 0], rot[..., 1], dim=-1) * rot[..., 2]).sum(-1) > 0
    last = (target[..., 3, :] - bottom).abs().amax(dim=-1)
    bad = (dev > tol) | ~right_handed | (last > tol)
    if bool(bad.any()):
        worst = float(torch.maximum(dev, last).max())
        raise ValueError(
            f"{owner}: target poses must be rigid transforms (orthonormal rotation with det +1, last row 0 0 0 1) "
            f"within {tol:g}; the worst deviates by {worst:.3g}. A rounded pose can be repaired with "
            "torchik.robots.orthonormalize(target)"
        )


def _check_rigid_numpy(t, tol: float, owner: str) -> None:
    import numpy as np

    if not np.isfinite(t).all():
        raise ValueError(f"{owner}: target contains NaN or inf; expected finite poses")
    rot = t[:, :3, :3]
    dev = np.abs(np.einsum("bki,bkj->bij", rot, rot) - np.eye(3)).max(axis=(1, 2))
    a, c = rot[:, :, 0], rot[:, :, 1]
    cross = np.stack([a[:, 1] * c[:, 2] - a[:, 2] * c[:, 1], a[:, 2] * c[:, 0] - a[:, 0] * c[:, 2],
                      a[:, 0] * c[:, 1] - a[:, 1] * c[:, 0]], axis=1)
    det = np.einsum("bi,bi->b", cross, rot[:, :, 2])
    last = np.abs(t[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    bad = (dev > tol) | ~(det > 0) | (last > tol)
    if bad.any():
        worst = float(np.maximum(dev, last).max())
        raise ValueError(
            f"{owner}: target poses must be rigid transforms (orthonormal rotation with det +1, last row 0 0 0 1) "
            f"within {tol:g}; the worst deviates by {worst:.3g}. A rounded pose can be repaired with "
            "torchik.robots.orthonormalize(target)"
        )


def position_targets(target: Tensor) -> Tensor:
    """Positions ``[..., 3]`` as poses ``[..., 4, 4]`` with identity rotation (to be solved with a position mask)."""
    pose = torch.zeros(*target.shape[:-1], 4, 4, dtype=target.dtype, device=target.device)
    pose[..., :3, :3] = torch.eye(3, dtype=target.dtype, device=target.device)
    pose[..., :3, 3] = target
    pose[..., 3, 3] = 1.0
    return pose


def check_position_targets(target: object, owner: str) -> None:
    if not isinstance(target, Tensor):
        raise TypeError(f"{owner}: target must be a torch.Tensor, got {type(target).__name__}")
    if not target.is_floating_point() or target.dtype not in (torch.float32, torch.float64):
        raise TypeError(f"{owner}: target must be a float32 or float64 tensor, got {target.dtype}")
    if not bool(torch.isfinite(target).all()):
        raise ValueError(f"{owner}: target contains NaN or inf; expected finite positions")


def check_mask(mask: object, lead: tuple[int, ...], like: Tensor, owner: str) -> Tensor:
    """The mask as a float tensor broadcast to ``[*lead, 6]`` (entries 0 or 1, at least one 1 per target)."""
    if not isinstance(mask, Tensor):
        try:
            mask = torch.as_tensor(mask, dtype=like.dtype)
        except (TypeError, ValueError) as err:
            raise TypeError(f"{owner}: mask must be a tensor or sequence of six 0/1 values, got {type(mask).__name__}") from err
    if mask.ndim == 0 or mask.shape[-1] != 6:
        raise ValueError(f"{owner}: mask must have shape [6] or [..., 6] over (x, y, z, rx, ry, rz), got {tuple(mask.shape)}")
    mask = mask.to(dtype=like.dtype, device=like.device)
    if not bool(((mask == 0) | (mask == 1)).all()):
        raise ValueError(f"{owner}: mask entries must be 0 (free) or 1 (constrained), got {mask.unique().tolist()}")
    try:
        mask = mask.expand(*lead, 6)
    except RuntimeError as err:
        raise ValueError(
            f"{owner}: mask of shape {tuple(mask.shape)} does not broadcast to the targets' leading shape {lead}"
        ) from err
    if mask.numel() and not bool((mask.sum(-1) > 0).all()):
        raise ValueError(f"{owner}: every mask must constrain at least one component, got an all-zero mask")
    return mask


def check_theta(theta: object, dof: int, lead: tuple[int, ...], owner: str, name: str = "theta0") -> Tensor:
    """Joint values ``[*lead, dof]`` (broadcast), finite floating point."""
    if not isinstance(theta, Tensor) or not theta.is_floating_point():
        kind = theta.dtype if isinstance(theta, Tensor) else type(theta).__name__
        raise TypeError(f"{owner}: {name} must be a floating-point tensor, got {kind}")
    if theta.ndim == 0 or theta.shape[-1] != dof:
        raise ValueError(f"{owner}: {name} must have shape [..., {dof}], got {tuple(theta.shape)}")
    try:
        theta = theta.expand(*lead, dof)
    except RuntimeError as err:
        raise ValueError(
            f"{owner}: {name} of shape {tuple(theta.shape)} does not broadcast to the targets' leading shape {lead}"
        ) from err
    if not bool(torch.isfinite(theta).all()):
        raise ValueError(f"{owner}: {name} contains NaN or inf; expected finite joint values")
    return theta
