"""Validation at the edge of :mod:`torchik.ik`: targets, masks, joint seeds. Each raises one TypeError or ValueError
that names the function and the argument."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from torchik import _numba
from torchik.geometry import RIGID_TOL, rigid_deviation

__all__ = ["RIGID_TOL", "check_device", "check_mask", "check_pose_targets", "check_theta", "position_targets"]

POSITION_MASK = (1.0, 1.0, 1.0, 0.0, 0.0, 0.0)


def _rigid_tol(dtype: torch.dtype) -> float:
    """:data:`RIGID_TOL` (float64), or ``100 ε`` of a lower precision when that is larger."""
    return max(RIGID_TOL, 100 * torch.finfo(dtype).eps)


def check_device(x: Tensor, owner: str, name: str, device: torch.device | None = None) -> None:
    """Raise unless ``x`` holds values (not a ``meta`` tensor) and, when ``device`` is given, lies on it."""
    if x.device.type == "meta":
        raise ValueError(f"{owner}: {name} is a 'meta' tensor, which holds no values; expected a CPU or CUDA tensor")
    if device is not None and x.device != device:
        raise ValueError(
            f"{owner}: {name} is on {x.device} but the targets are on {device}; move it with "
            f"{name}.to(target.device)"
        )


def check_pose_targets(target: object, owner: str) -> None:
    """Raise unless ``target`` is a finite floating-point ``[..., 4, 4]`` rigid transform (float32 or float64)."""
    if not isinstance(target, Tensor):
        raise TypeError(f"{owner}: target must be a torch.Tensor, got {type(target).__name__}")
    check_device(target, owner, "target")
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
    tol = _rigid_tol(target.dtype)
    if target.device.type == "cpu" and _numba.ENV_ENABLED:
        # The compiled check: a handful of torch calls on a 4x4 cost ~0.2 ms at batch 1, the kernel microseconds.
        # Only a failure goes on to the torch check below, which names it.
        from torchik.geometry import _kernels

        flat = np.ascontiguousarray(target.detach().reshape(-1, 4, 4).numpy(), dtype=np.float64)
        if _kernels.all_rigid(flat, tol):
            return
    if not bool(torch.isfinite(target).all()):
        raise ValueError(f"{owner}: target contains NaN or inf; expected finite poses")
    dev, right_handed = rigid_deviation(target)
    if bool(((dev > tol) | ~right_handed).any()):
        raise ValueError(
            f"{owner}: target poses must be rigid transforms (orthonormal rotation with det +1, last row 0 0 0 1) "
            f"within {tol:g}; the worst deviates by {float(dev.max()):.3g}. A rounded pose can be repaired with "
            "torchik.geometry.orthonormalize(target)"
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
    check_device(target, owner, "target")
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


def check_theta(theta: object, dof: int, lead: tuple[int, ...], owner: str, name: str = "theta0",
                device: torch.device | None = None) -> Tensor:
    """Joint values ``[*lead, dof]`` (broadcast), finite floating point, on ``device`` when given (the targets')."""
    if not isinstance(theta, Tensor) or not theta.is_floating_point():
        kind = theta.dtype if isinstance(theta, Tensor) else type(theta).__name__
        raise TypeError(f"{owner}: {name} must be a floating-point tensor, got {kind}")
    check_device(theta, owner, name, device)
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
