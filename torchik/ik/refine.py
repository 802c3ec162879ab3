"""Exact refinement of joint angles: damped least squares for the study's position targets (:func:`refine`)
and bounded Levenberg-Marquardt for full 6-D poses within joint limits (:func:`refine_pose`).

The solver of :mod:`torchik.ik.solver` seeds these from learned local models.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from torchik.ik import fast, kernels
from torchik.linalg import damped_least_squares
from torchik.robots import Robot

__all__ = ["IKSolution", "POSE_TOL", "POSE_ROT_TOL", "POSE_MAX_ITER", "POSE_DAMPING", "pose_error", "refine", "refine_pose"]

POSE_TOL = 1e-6
"""Default position tolerance of the pose solver (m)."""
POSE_ROT_TOL = 1e-6
"""Default orientation tolerance of the pose solver (rad)."""
POSE_MAX_ITER = 12
"""Default iterations per seed (per round of seeds on the torch path). Measured from the compiled path's
corrected seeds, 3000 poses per arm: 100 % success on the UR5, PUMA, HP6 and iiwa 14 at 10, 12 and 15, with 6 to
10 % fewer LM steps at 12 than at 15; the torch/NumPy fallback missed 2 UR5 poses in 3000 at 10, none at 12."""
POSE_DAMPING = 1e-9
"""λ̄ of the pose solver's Levenberg-Marquardt damping (m², a floor that keeps singular poses solvable)."""

class IKSolution(NamedTuple):
    """Answer of :meth:`LearnedIK.solve`.

    Attributes:
        theta: Joint angles. With a local seed model NaN where the target is out of the model's domain; with
            a quantizer seed model always finite and within the joint limits. Shape ``[..., dof]``.
        converged: True where the target was reached within the tolerance. Shape ``[...]``.
        in_domain: True where the model knows the target's region. Shape ``[...]``.
    """

    theta: Tensor
    converged: Tensor
    in_domain: Tensor


def pose_error(robot: Robot, pose: Tensor, target: Tensor, orientation: Tensor | None) -> Tensor:
    """Task-space error of a pose: position error, then (with an orientation) the rotation error.

    The rotation error is ``½ Σ_i r_i × r*_i`` over the columns of the current and target rotation matrices,
    the usual first-order rotation vector that vanishes exactly at the target orientation.

    Args:
        robot: The robot (for ``task_dim``).
        pose: End-effector poses. Shape ``[B, 4, 4]``.
        target: Target positions. Shape ``[B, task_dim]``.
        orientation: Target rotation, or None for position only. Shape ``[3, 3]``.

    Shape:
        - pose: ``[B, 4, 4]``
        - target: ``[B, task_dim]``
        - orientation: ``[3, 3]``
        - output: ``[B, task_dim]`` or ``[B, task_dim + 3]``

    Returns:
        The stacked error. Shape ``[B, task_dim]`` or ``[B, task_dim + 3]``.
    """
    err = target - pose[:, : robot.task_dim, 3]
    if orientation is None:
        return err
    rot = pose[:, :3, :3]
    rot_err = 0.5 * torch.cross(rot, orientation.expand_as(rot), dim=-2).sum(dim=-1)
    return torch.cat([err, rot_err], dim=-1)


def check_targets(robot: Robot, x: Tensor, owner: str) -> None:
    """Raise TypeError/ValueError (naming ``owner``) unless ``x`` is a finite float tensor ``[..., task_dim]``."""
    if not isinstance(x, Tensor):
        raise TypeError(f"{owner}: targets must be a torch.Tensor, got {type(x).__name__}")
    if x.ndim == 0 or x.shape[-1] != robot.task_dim:
        raise ValueError(
            f"{owner}: targets must have shape [..., {robot.task_dim}] for {robot.name!r}, got {tuple(x.shape)}"
        )
    if not x.is_floating_point():
        raise TypeError(f"{owner}: targets must be a floating-point tensor, got {x.dtype}")
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{owner}: targets contain NaN or inf; expected finite positions")


def refine(
    robot: Robot,
    theta0: Tensor,
    target: Tensor,
    *,
    max_iter: int = 20,
    tol: float = 1e-9,
    rot_tol: float = 1e-7,
    damping: float = 1e-12,
    max_step: float = 0.5,
    orientation: Tensor | None | str = "robot",
) -> tuple[Tensor, Tensor]:
    """Batched damped-least-squares IK refinement from initial joint angles.

    Each iteration solves ``Δθ = Jᵀ (J Jᵀ + λ I)⁻¹ e`` with ``J`` the geometric Jacobian rows that match the
    error ``e`` (position, plus orientation when the robot has a fixed one); a step longer than ``max_step``
    is scaled down to it, so a poor seed near a singularity cannot jump across the workspace. Converged
    queries are frozen.

    Args:
        robot: The robot.
        theta0: Initial joint angles, e.g. a local model's prediction. Shape ``[..., dof]``.
        target: Target end-effector positions. Shape ``[..., task_dim]``.
        max_iter: Maximum number of iterations.
        tol: Position tolerance in metres.
        rot_tol: Orientation tolerance (norm of the rotation error, radians).
        damping: λ, the DLS damping added to ``J Jᵀ`` (m² / rad²). Small, because the seeds are close:
            a larger λ slows convergence at the workspace boundary (the planar arm's θ2 = 0).
        max_step: Largest joint step per iteration (Euclidean norm, radians).
        orientation: ``"robot"`` uses ``robot.orientation`` (None for the planar arm and plain URDFs); a
            ``[3, 3]`` rotation or None overrides it.

    Shape:
        - theta0: ``[..., dof]``
        - target: ``[..., task_dim]``
        - output: ``([..., dof], [...])``

    Returns:
        ``(theta, converged)`` with shapes ``[..., dof]`` and ``[...]``.

    Raises:
        ValueError: On mismatched shapes, non-finite inputs or bad settings.

    Example:
        >>> from torchik.data import make_dataset
        >>> from torchik.robots import load_robot
        >>> robot = load_robot("puma560")
        >>> data = make_dataset(robot)
        >>> theta, ok = refine(robot, data.theta + 0.05, data.x)
        >>> bool(ok.all())
        True
    """
    check_targets(robot, target, "refine")
    if not isinstance(theta0, Tensor) or theta0.shape[-1:] != (robot.dof,):
        shape = tuple(theta0.shape) if isinstance(theta0, Tensor) else type(theta0).__name__
        raise ValueError(f"refine: theta0 must have shape [..., {robot.dof}] for {robot.name!r}, got {shape}")
    if theta0.shape[:-1] != target.shape[:-1]:
        raise ValueError(
            f"refine: theta0 {tuple(theta0.shape)} and target {tuple(target.shape)} must share leading dimensions"
        )
    if not theta0.is_floating_point():
        raise TypeError(f"refine: theta0 must be a floating-point tensor, got {theta0.dtype}")
    if not bool(torch.isfinite(theta0).all()):
        raise ValueError("refine: theta0 contains NaN or inf; expected finite joint angles")
    if isinstance(max_iter, bool) or not (isinstance(max_iter, int) and max_iter >= 0):
        raise ValueError(f"refine: max_iter must be a non-negative int, got {max_iter!r}")
    for name, value in (("tol", tol), ("rot_tol", rot_tol)):
        if not value > 0:
            raise ValueError(f"refine: {name} must be positive, got {value!r}")
    if not (damping >= 0 and math.isfinite(damping)):
        raise ValueError(f"refine: damping must be finite and non-negative, got {damping!r}")
    if not max_step > 0:
        raise ValueError(f"refine: max_step must be positive, got {max_step!r}")
    if isinstance(orientation, str):
        if orientation != "robot":
            raise ValueError(f"refine: orientation must be 'robot', None or a [3, 3] tensor, got {orientation!r}")
        orientation = robot.orientation
    if orientation is not None:
        if not isinstance(orientation, Tensor):
            raise TypeError(f"refine: orientation must be a [3, 3] tensor, got {type(orientation).__name__}")
        orientation = orientation.to(dtype=theta0.dtype, device=theta0.device)
        if orientation.shape != (3, 3):
            raise ValueError(f"refine: orientation must have shape [3, 3], got {tuple(orientation.shape)}")
        if not bool(torch.isfinite(orientation).all()):
            raise ValueError("refine: orientation contains NaN or inf; expected a finite rotation matrix")

    lead = theta0.shape[:-1]
    start = theta0.reshape(-1, robot.dof)
    # The output is its own copy: the working set starts as the caller's tensor, and writing the working set
    # back into a tensor it aliases is an error (max_iter=0 does exactly that).
    theta = start.clone()
    goal = target.reshape(-1, robot.task_dim).to(theta.dtype)
    # Error rows: position, then orientation; they are the Jacobian's leading rows (a 3-D task space with
    # orientation uses all six, a planar or position-only task its first task_dim).
    rows = robot.task_dim + (3 if orientation is not None else 0)
    converged = torch.zeros(theta.shape[0], dtype=torch.bool, device=theta.device)
    # The unconverged queries are worked on as compact tensors; converged ones are written back and dropped.
    index = torch.arange(theta.shape[0], device=theta.device)
    work, work_goal = start, goal
    for iteration in range(max_iter + 1):
        pose, jac = robot.pose_and_jacobian(work)
        err = pose_error(robot, pose, work_goal, orientation)
        done = err[:, : robot.task_dim].norm(dim=-1) <= tol
        if orientation is not None:
            done &= err[:, robot.task_dim :].norm(dim=-1) <= rot_tol
        if bool(done.any()):
            theta[index[done]] = work[done]
            converged[index[done]] = True
            keep = ~done
            work, work_goal, index, jac, err = work[keep], work_goal[keep], index[keep], jac[keep], err[keep]
        if index.numel() == 0 or iteration == max_iter:
            break
        step = damped_least_squares(jac[:, :rows], err, damping)
        norm = step.norm(dim=-1, keepdim=True)
        # Written so that max_step = inf leaves the step alone (inf / inf would be NaN).
        work = work + torch.where(norm > max_step, step * (max_step / norm), step)
    theta[index] = work
    return theta.reshape(*lead, robot.dof), converged.reshape(lead)


def check_pose_targets(target: Tensor, owner: str) -> None:
    """Raise TypeError/ValueError (naming ``owner``) unless ``target`` is a finite float ``[..., 4, 4]`` rigid transform."""
    if not isinstance(target, Tensor):
        raise TypeError(f"{owner}: target must be a torch.Tensor, got {type(target).__name__}")
    if not target.is_floating_point():
        raise TypeError(f"{owner}: target must be a floating-point tensor, got {target.dtype}")
    if target.ndim < 2 or target.shape[-2:] != (4, 4):
        raise ValueError(f"{owner}: target poses must have shape [..., 4, 4], got {tuple(target.shape)}")
    tol = max(1e-6, 100 * torch.finfo(target.dtype).eps)
    if fast.ENABLED and target.dtype == torch.float64 and target.device.type == "cpu":
        # The same tests in one compiled call (the torch ones below cost ~40 µs at batch 1); they only run
        # again, below, to say what is wrong.
        if fast.rigid_ok(target.detach().numpy().reshape(-1, 4, 4), tol):
            return
    if not bool(torch.isfinite(target).all()):
        raise ValueError(f"{owner}: target contains NaN or inf; expected finite poses")
    if target.numel() == 0:
        return
    # A target must be a rigid transform: orthonormal, right-handed rotation and last row (0, 0, 0, 1).
    rot = target[..., :3, :3]
    eye = torch.eye(3, dtype=target.dtype, device=target.device)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=target.dtype, device=target.device)
    orthonormal = (rot.transpose(-1, -2) @ rot - eye).abs().amax(dim=(-2, -1)) <= tol
    right_handed = (torch.cross(rot[..., 0], rot[..., 1], dim=-1) * rot[..., 2]).sum(-1) > 0
    last_row = (target[..., 3, :] - bottom).abs().amax(dim=-1) <= tol
    if not bool((orthonormal & right_handed & last_row).all()):
        raise ValueError(
            f"{owner}: target poses must be rigid transforms (orthonormal rotation with det +1, last row "
            "0 0 0 1)"
        )


def check_settings(owner: str, max_iter: object, tol: object, rot_tol: object, damping: object) -> None:
    """Raise TypeError/ValueError (naming ``owner``) unless the refinement settings are valid."""
    if isinstance(max_iter, bool) or not isinstance(max_iter, int):
        raise TypeError(f"{owner}: max_iter must be an int, got {type(max_iter).__name__}")
    if max_iter < 0:
        raise ValueError(f"{owner}: max_iter must be >= 0, got {max_iter}")
    for name, value in (("tol", tol), ("rot_tol", rot_tol), ("damping", damping)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"{owner}: {name} must be a number, got {type(value).__name__}")
    for name, value in (("tol", tol), ("rot_tol", rot_tol)):
        if not (value > 0 and math.isfinite(value)):
            raise ValueError(f"{owner}: {name} must be a finite number > 0, got {value!r}")
    if not (damping >= 0 and math.isfinite(damping)):
        raise ValueError(f"{owner}: damping must be a finite number >= 0, got {damping!r}")


def refine_pose(
    robot: Robot,
    theta0: Tensor,
    target: Tensor,
    *,
    max_iter: int = 30,
    tol: float = POSE_TOL,
    rot_tol: float = POSE_ROT_TOL,
    damping: float = POSE_DAMPING,
) -> tuple[Tensor, Tensor]:
    """Bounded Levenberg-Marquardt refinement of joint angles towards full 6-D target poses.

    Each step solves ``(Jᵀ J + (w|e|² + λ̄) I) Δθ = Jᵀ e`` (Sugihara's damping, with the weight w of
    :data:`torchik.ik.kernels.ERROR_DAMPING`) for the error ``e`` made of the position difference and the
    rotation vector ``log(R* Rᵀ)``, both in the base frame, and ``J`` the geometric Jacobian; then continuous
    joints are wrapped and every other joint is clipped to its limits. For a redundant arm the step is the
    minimum-norm one, so the answer stays near the seed.

    Autograd: where ``theta0`` or ``target`` requires grad (and grad mode is on), the iterations run in torch
    and ``theta`` carries the gradient of the unrolled iterations (at a converged 6-DOF answer, the
    implicit-function theorem's ``dθ = J⁻¹ ξ``; clipped joints get none). Otherwise float64 CPU batches take
    the compiled path of :mod:`torchik.ik.fast` (or NumPy without numba), whose answer has no history.

    Args:
        robot: The robot.
        theta0: Initial joint angles, inside the limits. Shape ``[..., dof]``.
        target: Target end-effector poses (homogeneous, base frame). Shape ``[..., 4, 4]``.
        max_iter: Most iterations.
        tol: Position tolerance in metres.
        rot_tol: Orientation tolerance in radians (the angle between the orientations).
        damping: λ̄, the constant part of the damping.

    Shape:
        - theta0: ``[..., dof]``
        - target: ``[..., 4, 4]``
        - output: ``([..., dof], [...])``

    Returns:
        ``(theta [..., dof], converged [...])``; ``theta`` always lies within the joint limits.

    Raises:
        TypeError: For non-tensor or integer inputs.
        ValueError: On mismatched shapes, non-finite inputs or bad settings.
    """
    check_pose_targets(target, "refine_pose")
    if not isinstance(theta0, Tensor) or not theta0.is_floating_point():
        kind = theta0.dtype if isinstance(theta0, Tensor) else type(theta0).__name__
        raise TypeError(f"refine_pose: theta0 must be a floating-point tensor, got {kind}")
    if theta0.shape[-1:] != (robot.dof,) or theta0.shape[:-1] != target.shape[:-2]:
        raise ValueError(
            f"refine_pose: theta0 must have shape [..., {robot.dof}] with the leading dimensions of target "
            f"{tuple(target.shape)}, got {tuple(theta0.shape)}"
        )
    if not bool(torch.isfinite(theta0).all()):
        raise ValueError("refine_pose: theta0 contains NaN or inf; expected finite joint angles")
    check_settings("refine_pose", max_iter, tol, rot_tol, damping)
    lead = theta0.shape[:-1]
    theta = theta0.reshape(-1, robot.dof)
    goal = target.reshape(-1, 4, 4).to(theta.dtype)
    bounds = kernels.joint_bounds(robot.joint_limits, robot.joint_types, theta)
    out = kernels.refine_batch(
        robot, kernels.project(theta, bounds), goal, bounds, width=1, rows=6, max_iter=max_iter, tol=tol,
        rot_tol=rot_tol, damping=damping, reach=robot.reach,
    )
    return out.theta.reshape(*lead, robot.dof), out.converged.reshape(lead)


