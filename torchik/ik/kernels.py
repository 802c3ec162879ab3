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

import numpy as np
import torch
from torch import Tensor

from torchik.ik import fast
from torchik.linalg import spd_solve

TWO_PI = 2 * math.pi


class JointBounds(NamedTuple):
    """Joint limits in the dtype and on the device of a batch.

    Attributes:
        lower: Lower limits. Shape ``[dof]``.
        upper: Upper limits. Shape ``[dof]``.
        wrap: True for continuous joints (wrapped into ``[lower, lower + 2π)``). Shape ``[dof]``.
        angular: True for revolute and continuous joints (compared modulo 2π). Shape ``[dof]``.
        any_wrap: Whether any joint is continuous (a Python bool, so the loop skips the wrap otherwise).
    """

    lower: Tensor
    upper: Tensor
    wrap: Tensor
    angular: Tensor
    any_wrap: bool


def joint_bounds(joint_limits: Tensor, joint_types: tuple[str, ...], like: Tensor) -> JointBounds:
    """The :class:`JointBounds` of a robot in the dtype and on the device of ``like``."""
    limits = joint_limits.to(dtype=like.dtype, device=like.device)
    wrap = torch.tensor([t == "continuous" for t in joint_types], device=like.device)
    angular = torch.tensor([t != "prismatic" for t in joint_types], device=like.device)
    return JointBounds(limits[:, 0], limits[:, 1], wrap, angular, "continuous" in joint_types)


def project(theta: Tensor, bounds: JointBounds) -> Tensor:
    """Wrap continuous joints into their window and clip the others to their limits. Shape ``[..., dof]``."""
    if bounds.any_wrap:
        wrapped = bounds.lower + torch.remainder(theta - bounds.lower, TWO_PI)
        theta = torch.where(bounds.wrap, wrapped, theta)
    return torch.clamp(theta, bounds.lower, bounds.upper)


# Entries (2, 1), (0, 2), (1, 0) of a skew-symmetric matrix: its axial vector.
_AXIAL_ROW, _AXIAL_COL = (2, 0, 1), (1, 2, 0)


def rotation_log(rot: Tensor) -> Tensor:
    """Rotation vector (axis times angle in [0, π]) of rotation matrices ``[B, 3, 3]`` -> ``[B, 3]``.

    From the skew part ``R − Rᵀ``, whose axial vector is ``2 sin φ · axis``, and the trace ``1 + 2 cos φ``:
    ``φ = atan2(2 sin φ, 2 cos φ)``. It is exact except at φ = π, where the skew part vanishes; a seed upside
    down from its target is rare among the nearest prototypes and simply fails, and the next seed is tried.
    """
    v = (rot - rot.transpose(-1, -2))[:, _AXIAL_ROW, _AXIAL_COL]
    sin2 = v.norm(dim=-1, keepdim=True)
    cos2 = rot.diagonal(dim1=-2, dim2=-1).sum(-1, keepdim=True) - 1.0
    # φ / (2 sin φ) -> 1/2 as φ -> 0; the clamp keeps 0 / 0 out (v is 0 there, so the product is 0 either way).
    return v * (torch.atan2(sin2, cos2) / sin2.clamp_min(torch.finfo(rot.dtype).tiny))


def pose_error(pose: Tensor, goal_p: Tensor, goal_r: Tensor | None) -> Tensor:
    """Error from ``pose`` to a goal: position difference, then (with ``goal_r``) the rotation vector.

    The rotation part is ``log(R* Rᵀ)`` in the base frame, the angular-velocity direction of the geometric
    Jacobian's lower rows, and its norm is the exact angle between the orientations.

    Args:
        pose: Current poses. Shape ``[B, 4, 4]``.
        goal_p: Goal positions. Shape ``[B, p]`` (p = 3, or the task's width without orientation).
        goal_r: Goal rotations ``[B, 3, 3]``, or None for a position goal.

    Returns:
        The error. Shape ``[B, 6]`` or ``[B, p]``.
    """
    pos = goal_p - pose[:, : goal_p.shape[1], 3]
    if goal_r is None:
        return pos
    rot = rotation_log(goal_r @ pose[:, :3, :3].transpose(-1, -2))
    return torch.cat([pos, rot], dim=-1)


ERROR_DAMPING = 0.05
"""w in the damping ``w |e|² + λ̄``: Sugihara's ½ damps seeds a few tenths away more than they need (measured
on the UR5 from the nearest prototype: 10.7 iterations on average at ½, 7.6 at 0.05, equal success)."""


def lm_step(jac: Tensor, err: Tensor, lam: Tensor) -> Tensor:
    """Levenberg-Marquardt step ``Jᵀ (J Jᵀ + λ I)⁻¹ e`` for per-row damping λ. ``[B, r, d], [B, r], [B] -> [B, d]``."""
    gram = jac @ jac.transpose(-1, -2)
    gram.diagonal(dim1=-2, dim2=-1).add_(lam[:, None])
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
    Each iteration is a few dozen tensor operations: at small batches their fixed cost, not the arithmetic,
    is the time.

    Float64 CPU pose batches without autograd take a faster path with the same iterations: the compiled
    kernel of :mod:`torchik.ik.fast` when numba is installed (:data:`torchik.ik.fast.ENABLED`; a group's seeds
    are then tried one after the other, in order, instead of in lockstep), else NumPy up to
    :data:`NUMPY_ROWS` rows. Inputs that require grad stay on torch, so the answer is differentiable (through
    the unrolled iterations).

    Args:
        robot: The robot.
        theta: Seeds, inside the limits. Shape ``[G · width, dof]``.
        target: Targets: poses ``[G · width, 4, 4]`` (``rows == 6``) or positions ``[G · width, rows]``.
        bounds: The joint limits.
        width: Seeds per group.
        rows: Error rows: 6 for a pose, else the position's width.
        max_iter: Most iterations.
        tol: Position tolerance.
        rot_tol: Orientation tolerance.
        damping: λ̄, the constant part of the damping ``w |e|² + λ̄`` (:data:`ERROR_DAMPING` is w).
        reach: An upper bound of the base-to-tip distance; targets farther away are not refined. None: all.
    """
    plain = theta.device.type == "cpu" and theta.dtype == torch.float64 and not (
        torch.is_grad_enabled() and (theta.requires_grad or target.requires_grad)
    )
    if rows == 6 and plain and fast.ENABLED:
        dof = theta.shape[1]
        out, ok = fast.refine_groups(
            robot, theta.detach().numpy().reshape(-1, width, dof), target.detach().numpy()[::width], bounds,
            max_iter=max_iter, tol=tol, rot_tol=rot_tol, damping=damping, error_damping=ERROR_DAMPING, reach=reach,
        )
        return Refined(torch.from_numpy(out), torch.from_numpy(ok))
    if rows == 6 and plain and theta.shape[0] <= NUMPY_ROWS:
        return _refine_numpy(
            robot, theta, target, bounds, width=width, max_iter=max_iter, tol=tol, rot_tol=rot_tol,
            damping=damping, reach=reach,
        )
    dof = theta.shape[1]
    groups = theta.shape[0] // width
    out = theta[::width].clone()
    converged = torch.zeros(groups, dtype=torch.bool, device=theta.device)
    index = torch.arange(groups, device=theta.device)
    every = 1 if theta.device.type == "cpu" else 4
    work = theta
    goal_p = target[:, :3, 3] if rows == 6 else target
    goal_r = target[:, :3, :3] if rows == 6 else None
    if reach is not None:
        # Targets beyond the reach are unreachable from any seed: they keep their first seed, unrefined (an
        # error of 1e300 m would overflow the damping).
        near = (goal_p.norm(dim=-1) <= reach).reshape(-1, width)[:, 0]
        keep = near.repeat_interleave(width)
        work, goal_p, index = work[keep], goal_p[keep], index[near]
        goal_r = None if goal_r is None else goal_r[keep]
    # Squared tolerances as one matrix product: column 0 sums the position rows over tol², column 1 the
    # rotation rows over rot_tol²; a row is done when both sums are at most 1.
    scale = torch.zeros(rows, 2, dtype=theta.dtype, device=theta.device)
    scale[:3, 0] = 1.0 / tol**2
    scale[3:, 1] = 1.0 / rot_tol**2
    for iteration in range(max_iter + 1):
        if work.shape[0] == 0:
            break
        pose, jac = robot.pose_and_jacobian(work, check_finite=False)
        err = pose_error(pose, goal_p, goal_r)
        sq = err * err
        if iteration % every == 0 or iteration == max_iter:
            done = ((sq @ scale) <= 1.0).all(dim=-1).reshape(-1, width)
            hit = done.any(dim=1)
            if bool(hit.any()):
                first = done.to(torch.uint8).argmax(dim=1)
                pick = torch.arange(hit.shape[0], device=theta.device) * width + first
                out[index[hit]] = work[pick[hit]]
                converged[index[hit]] = True
                keep = (~hit).repeat_interleave(width)
                work, goal_p, jac, err, sq, index = work[keep], goal_p[keep], jac[keep], err[keep], sq[keep], index[~hit]
                goal_r = None if goal_r is None else goal_r[keep]
            if index.numel() == 0 or iteration == max_iter:
                break
        lam = ERROR_DAMPING * sq.sum(dim=-1) + damping
        step = lm_step(jac if rows == 6 else jac[:, :rows], err, lam)
        work = project(work + step, bounds)
    out[index] = work.reshape(-1, width, dof)[:, 0]
    return Refined(out, converged)


NUMPY_ROWS = 1 << 14
"""Float64 CPU pose batches of at most this many rows are refined in NumPy (:func:`_refine_numpy`): a NumPy
call costs a fraction of a torch call's dispatch, which is the whole time of a step at batch 1, and NumPy's
stacked small products stay faster up to thousands of rows (measured, one thread: UR5 at batch 1000, 50 µs
per query against 62 µs in torch; iiwa 14, 54 against 66). The bound keeps the work arrays near 15 MB."""


def _rotation_log_numpy(rot: np.ndarray) -> np.ndarray:
    """:func:`rotation_log` in NumPy. ``[B, 3, 3] -> [B, 3]``."""
    v = (rot - rot.transpose(0, 2, 1))[:, _AXIAL_ROW, _AXIAL_COL]
    sin2 = np.sqrt((v * v).sum(-1, keepdims=True))
    cos2 = np.trace(rot, axis1=-2, axis2=-1)[:, None] - 1.0
    return v * (np.arctan2(sin2, cos2) / np.maximum(sin2, np.finfo(np.float64).tiny))


def _refine_numpy(
    robot, theta: Tensor, target: Tensor, bounds: JointBounds, *, width: int, max_iter: int, tol: float,
    rot_tol: float, damping: float, reach: float | None,
) -> Refined:
    """:func:`refine_batch` for small float64 CPU pose batches, in NumPy (same steps, same answers up to rounding)."""
    dof = theta.shape[1]
    work = theta.detach().numpy().copy()
    goal = target.detach().numpy()
    lower, upper = bounds.lower.numpy(), bounds.upper.numpy()
    wrap = bounds.wrap.numpy() if bounds.any_wrap else None
    out = work[::width].copy()
    converged = np.zeros(out.shape[0], dtype=bool)
    index = np.arange(out.shape[0])
    goal_p, goal_r = goal[:, :3, 3], goal[:, :3, :3]
    if reach is not None:
        with np.errstate(over="ignore"):  # a target 1e300 m away is simply not near
            near = (np.sqrt((goal_p * goal_p).sum(-1)) <= reach).reshape(-1, width)[:, 0]
        keep = np.repeat(near, width)
        work, goal_p, goal_r, index = work[keep], goal_p[keep], goal_r[keep], index[near]
    tol2, rot_tol2 = tol * tol, rot_tol * rot_tol
    eye = np.eye(6)
    for iteration in range(max_iter + 1):
        if work.shape[0] == 0:
            break
        pose, jac = robot.pose_and_jacobian_numpy(work)
        err = np.concatenate(
            (goal_p - pose[:, :3, 3], _rotation_log_numpy(goal_r @ pose[:, :3, :3].transpose(0, 2, 1))), axis=-1
        )
        sq = err * err
        done = ((sq[:, :3].sum(-1) <= tol2) & (sq[:, 3:].sum(-1) <= rot_tol2)).reshape(-1, width)
        hit = done.any(axis=1)
        if hit.any():
            pick = np.arange(hit.shape[0]) * width + done.argmax(axis=1)
            out[index[hit]] = work[pick[hit]]
            converged[index[hit]] = True
            keep = np.repeat(~hit, width)
            work, goal_p, goal_r, jac, err, sq, index = (
                work[keep], goal_p[keep], goal_r[keep], jac[keep], err[keep], sq[keep], index[~hit]
            )
        if index.shape[0] == 0 or iteration == max_iter:
            break
        lam = ERROR_DAMPING * sq.sum(-1) + damping
        jt = jac.transpose(0, 2, 1)
        gram = jac @ jt + lam[:, None, None] * eye
        work = work + (jt @ np.linalg.solve(gram, err[..., None]))[..., 0]
        if wrap is not None:
            work = np.where(wrap, lower + np.remainder(work - lower, TWO_PI), work)
        work = np.clip(work, lower, upper)
    out[index] = work.reshape(-1, width, dof)[:, 0]
    return Refined(torch.from_numpy(out), torch.from_numpy(converged))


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
