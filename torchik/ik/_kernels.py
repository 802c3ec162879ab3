"""Kernels of the pose IK solver: the 6-D pose error, bounded Levenberg-Marquardt and distinct-solution selection.

Everything here is unchecked and works on flat batches ``[B, ...]``; :mod:`torchik.ik` validates at the edge.

The refinement is Sugihara's Levenberg-Marquardt method (T. Sugihara, "Solvability-unconcerned inverse
kinematics by the Levenberg-Marquardt method", IEEE T-RO 27(5), 2011): the step solves
``(Jᵀ J + (E + λ̄) I) Δθ = Jᵀ e`` with ``E = w |e|²`` (Sugihara takes w = ½, see :data:`ERROR_DAMPING`), so the damping is large far from the target (a short,
gradient-like step that cannot jump across the workspace) and vanishes at it (Gauss-Newton, quadratic
convergence; for a redundant arm the minimum-norm step). It is computed as ``Jᵀ (J Jᵀ + (E + λ̄) I)⁻¹ e``
(the same vector by the push-through identity), a 6×6 system whatever the number of joints. After each step
the joints are projected onto their limits: continuous joints are wrapped into their one-turn window, the
others clipped to ``[lower, upper]``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from torchik.linalg import spd_solve

TWO_PI = 2 * math.pi


class JointBounds(NamedTuple):
    """Joint limits in the dtype and on the device of a batch.

    Attributes:
        lower: Lower limits. Shape ``[dof]``.
        upper: Upper limits. Shape ``[dof]``.
        wrap: True for continuous joints (wrapped into ``[lower, lower + 2π)``). Shape ``[dof]``.
        angular: True for revolute and continuous joints (compared modulo 2π). Shape ``[dof]``.
    """

    lower: Tensor
    upper: Tensor
    wrap: Tensor
    angular: Tensor


def joint_bounds(joint_limits: Tensor, joint_types: tuple[str, ...], like: Tensor) -> JointBounds:
    """The :class:`JointBounds` of a robot in the dtype and on the device of ``like``."""
    limits = joint_limits.to(dtype=like.dtype, device=like.device)
    wrap = torch.tensor([t == "continuous" for t in joint_types], device=like.device)
    angular = torch.tensor([t != "prismatic" for t in joint_types], device=like.device)
    return JointBounds(limits[:, 0], limits[:, 1], wrap, angular)


def project(theta: Tensor, bounds: JointBounds) -> Tensor:
    """Wrap continuous joints into their window and clip the others to their limits. Shape ``[..., dof]``."""
    wrapped = bounds.lower + torch.remainder(theta - bounds.lower, TWO_PI)
    theta = torch.where(bounds.wrap, wrapped, theta)
    return torch.minimum(torch.maximum(theta, bounds.lower), bounds.upper)


def rotation_log(rot: Tensor) -> Tensor:
    """Rotation vector (axis times angle in [0, π]) of rotation matrices ``[B, 3, 3]`` -> ``[B, 3]``.

    From the skew part ``v = sin φ · axis`` and the trace ``cos φ``: ``v φ / sin φ``. It is exact except at
    φ = π, where ``v`` vanishes; a seed upside down from its target is rare among the nearest prototypes and
    simply fails, and the next seed is tried.
    """
    v = 0.5 * torch.stack(
        [rot[:, 2, 1] - rot[:, 1, 2], rot[:, 0, 2] - rot[:, 2, 0], rot[:, 1, 0] - rot[:, 0, 1]], dim=-1
    )
    cos = 0.5 * (rot.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0)
    sin = v.norm(dim=-1, keepdim=True)
    # φ / sin φ -> 1 as φ -> 0; the clamp keeps 0 / 0 out (v is 0 there, so the product is 0 either way).
    return v * (torch.atan2(sin, cos[:, None]) / sin.clamp_min(torch.finfo(rot.dtype).tiny))


def pose_error(pose: Tensor, target: Tensor, rows: int) -> Tensor:
    """Error from ``pose`` to ``target``: position difference, then (``rows == 6``) the rotation vector.

    The rotation part is ``log(R* Rᵀ)`` in the base frame, the angular-velocity direction of the geometric
    Jacobian's lower rows, and its norm is the exact angle between the orientations.

    Args:
        pose: Current poses. Shape ``[B, 4, 4]``.
        target: Target poses ``[B, 4, 4]`` (``rows == 6``) or positions ``[B, rows]``.
        rows: 6 (pose) or the position's width (position target ``[B, rows]``).

    Returns:
        The error. Shape ``[B, rows]``.
    """
    if rows < 6:
        return target - pose[:, :rows, 3]
    pos = target[:, :3, 3] - pose[:, :3, 3]
    rot = rotation_log(target[:, :3, :3] @ pose[:, :3, :3].transpose(-1, -2))
    return torch.cat([pos, rot], dim=-1)


def reached(err: Tensor, tol: float, rot_tol: float) -> Tensor:
    """True where the position error is at most ``tol`` and the rotation error at most ``rot_tol``. ``[B]``."""
    if err.shape[1] < 6:
        return err.norm(dim=-1) <= tol
    return (err[:, :3].norm(dim=-1) <= tol) & (err[:, 3:].norm(dim=-1) <= rot_tol)


ERROR_DAMPING = 0.05
"""w in the damping ``w |e|² + λ̄``: Sugihara's ½ damps seeds a few tenths away more than they need (measured
on the UR5 from the nearest prototype: 10.7 iterations on average at ½, 7.6 at 0.05, equal success)."""


def lm_step(jac: Tensor, err: Tensor, damping: float) -> Tensor:
    """Levenberg-Marquardt step ``Jᵀ (J Jᵀ + (w |e|² + λ̄) I)⁻¹ e``. ``[B, r, d], [B, r] -> [B, d]``."""
    lam = ERROR_DAMPING * (err * err).sum(dim=-1) + damping
    gram = jac @ jac.transpose(-1, -2)
    gram = gram + lam[:, None, None] * torch.eye(jac.shape[1], dtype=jac.dtype, device=jac.device)
    return (jac.transpose(-1, -2) @ spd_solve(gram, err[..., None]))[..., 0]


class Refined(NamedTuple):
    """Result of :func:`refine_batch`: joint angles ``[G, dof]`` and convergence ``[G]`` per group of seeds."""

    theta: Tensor
    converged: Tensor


def refine_batch(
    robot,
    theta: Tensor,
    target: Tensor,
    bounds: JointBounds,
    *,
    width: int,
    rows: int,
    max_iter: int,
    tol: float,
    rot_tol: float,
    damping: float,
    reach: float | None = None,
) -> Refined:
    """Bounded Levenberg-Marquardt from ``G · width`` seeds towards their targets, ``width`` seeds per group.

    Rows ``[g · width, (g + 1) · width)`` are the seeds of group g (one target). A group is done as soon as
    one of its seeds converges (the first such seed is its answer), and all its rows leave the working set,
    so late iterations cost only the stragglers. A group that never converges answers with its first seed's
    last iterate (refined and within the limits). On the CPU the check runs every iteration (it costs
    nothing there); on an accelerator every fourth, to keep host synchronisations out of most iterations.

    Args:
        robot: The robot.
        theta: Seeds, inside the limits. Shape ``[G · width, dof]``.
        target: Targets: poses ``[G · width, 4, 4]`` (``rows == 6``) or positions ``[G · width, rows]``.
        bounds: The joint limits.
        width: Seeds per group.
        rows: Error rows (see :func:`pose_error`).
        max_iter: Most iterations.
        tol: Position tolerance.
        rot_tol: Orientation tolerance.
        damping: λ̄ of :func:`lm_step`.
        reach: An upper bound of the base-to-tip distance; targets farther away are not refined. None: all.
    """
    dof = theta.shape[1]
    groups = theta.shape[0] // width
    out = theta[::width].clone()
    converged = torch.zeros(groups, dtype=torch.bool, device=theta.device)
    index = torch.arange(groups, device=theta.device)
    every = 1 if theta.device.type == "cpu" else 4
    work, goal = theta, target
    if reach is not None:
        # Targets beyond the reach are unreachable from any seed: they keep their first seed, unrefined (an
        # error of 1e300 m would overflow the damping).
        position = goal[:, :3, 3] if rows == 6 else goal
        near = (position.norm(dim=-1) <= reach).reshape(-1, width)[:, 0]
        keep = near.repeat_interleave(width)
        work, goal, index = work[keep], goal[keep], index[near]
    for iteration in range(max_iter + 1):
        if work.shape[0] == 0:
            break
        pose, jac = robot.pose_and_jacobian(work, check_finite=False)
        err = pose_error(pose, goal, rows)
        if iteration % every == 0 or iteration == max_iter:
            done = reached(err, tol, rot_tol).reshape(-1, width)
            hit = done.any(dim=1)
            if bool(hit.any()):
                first = done.to(torch.uint8).argmax(dim=1)
                pick = torch.arange(hit.shape[0], device=theta.device) * width + first
                out[index[hit]] = work[pick[hit]]
                converged[index[hit]] = True
                keep = (~hit).repeat_interleave(width)
                work, goal, jac, err, index = work[keep], goal[keep], jac[keep], err[keep], index[~hit]
            if index.numel() == 0 or iteration == max_iter:
                break
        work = project(work + lm_step(jac[:, :rows], err, damping), bounds)
    out[index] = work.reshape(-1, width, dof)[:, 0]
    return Refined(out, converged)


def angular_difference(a: Tensor, b: Tensor, angular: Tensor) -> Tensor:
    """``a - b`` with revolute and continuous joints taken modulo 2π into ``[-π, π)``. Broadcasts."""
    diff = a - b
    return torch.where(angular, torch.remainder(diff + math.pi, TWO_PI) - math.pi, diff)


def distinct(theta: Tensor, valid: Tensor, angular: Tensor, separation: float, max_solutions: int) -> tuple[Tensor, Tensor]:
    """Keep the valid candidates that differ from every earlier valid one by more than ``separation``.

    Two candidates are the same solution when every joint differs by at most ``separation`` (modulo 2π for
    angular joints). The kept ones are moved to the front, in candidate order.

    Args:
        theta: Candidates. Shape ``[B, M, dof]``.
        valid: Converged candidates. Shape ``[B, M]``.
        angular: Angular joints. Shape ``[dof]``.
        separation: Joint-wise distance below which two candidates are one solution.
        max_solutions: S, the number of slots returned.

    Returns:
        ``(theta [B, S, dof], valid [B, S])``; invalid slots hold NaN.
    """
    b, m, dof = theta.shape
    diff = angular_difference(theta[:, :, None, :], theta[:, None, :, :], angular).abs().amax(dim=-1)
    same = diff <= separation
    earlier = torch.ones(m, m, dtype=torch.bool, device=theta.device).tril(-1)
    # j duplicates an earlier valid i: converged solutions of one branch agree to far below the separation,
    # so comparing with every earlier valid candidate (not only the kept ones) gives the same answer.
    duplicate = (same & earlier & valid[:, None, :]).any(dim=-1)
    keep = valid & ~duplicate
    # A stable sort on ~keep moves the kept candidates to the front in their original order.
    order = torch.sort((~keep).to(torch.uint8), dim=1, stable=True).indices[:, :max_solutions]
    kept = keep.gather(1, order)
    picked = theta.gather(1, order[..., None].expand(-1, -1, dof))
    picked = torch.where(kept[..., None], picked, torch.full_like(picked, float("nan")))
    if picked.shape[1] < max_solutions:
        pad = max_solutions - picked.shape[1]
        picked = torch.cat([picked, picked.new_full((b, pad, dof), float("nan"))], dim=1)
        kept = torch.cat([kept, kept.new_zeros(b, pad)], dim=1)
    return picked, kept
